//! The box must hold what the camera saw: after the last step, a box that observed
//! points stick out of is grown on that side until it holds them.
//!
//! The network regresses a size within the range of the instances it was trained on.
//! An unseen instance outside that range (REAL275's test camera with its long lens, 18 cm
//! against the train cameras' 4–14; the largest test laptop) gets a box that is too
//! short, and its centre sits where the shorter box fits the points, so the lens or the
//! laptop's edge sticks out of one face (docs/training.md, "Session 25"). The observed
//! points bound the object from below on each side they reach, whatever the instance:
//! where a robust extreme of the points lies beyond a face, that face moves out to it.
//! A face is never moved in: the camera sees one side of an object, and no point says
//! where the unseen side ends.
//!
//! Robust, because a mask leaks: points within the box grown by [`Extent::gate`] per
//! axis count (farther ones are background), and per axis the [`Extent::quantile`] and
//! 1 − quantile of their coordinates are the extremes, so a few stray points (flying
//! pixels at depth edges, the table beside the base) do not move a face. Both are fitted
//! per category on bags of train instances (`georef calibrate`, [`crate::calibrate`]).

use crate::geometry::PoseEstimate;
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Fewer points than this within the gate leave the box as it is: too few to tell an
/// object's edge from stray points.
pub const MIN_POINTS: usize = 20;

/// The largest [`Extent::quantile`] accepted: beyond it the extremes are no longer the
/// object's edges.
pub const MAX_QUANTILE: f64 = 0.25;

/// The largest [`Extent::gate`] accepted.
pub const MAX_GATE: f64 = 3.0;

/// How a category's box is grown to hold its observed points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extent {
    /// Per axis, the share of the gated points allowed beyond each face (0–[`MAX_QUANTILE`]).
    pub quantile: f64,
    /// Points count when they lie within the box grown by this factor per axis about its
    /// centre (1–[`MAX_GATE`]).
    pub gate: f64,
}

impl Extent {
    /// Checks both settings are in range.
    pub fn check(&self) -> Result<(), String> {
        if !(self.quantile.is_finite() && (0.0..=MAX_QUANTILE).contains(&self.quantile)) {
            return Err(format!("extent quantile {} is not within 0..={MAX_QUANTILE}", self.quantile));
        }
        if !(self.gate.is_finite() && (1.0..=MAX_GATE).contains(&self.gate)) {
            return Err(format!("extent gate {} is not within 1..={MAX_GATE}", self.gate));
        }
        Ok(())
    }

    /// `pose` with its box grown, face by face, to the robust extremes of the observed
    /// `cloud` (camera frame) that lie beyond it; the rotation is kept, and the centre
    /// moves by half of each face's growth. A pose that is not finite, or too few points
    /// within the gate, give `pose` back.
    pub fn contain(&self, cloud: &[Point3<f32>], pose: &PoseEstimate) -> PoseEstimate {
        let half = pose.size / 2.0;
        let finite = pose.rotation.iter().chain(pose.translation.iter()).chain(pose.size.iter()).all(|v| v.is_finite());
        if !finite || !half.iter().all(|h| *h > 0.0) {
            return *pose;
        }
        let reach = half * self.gate;
        let inverse = pose.rotation.transpose();
        let local: Vec<Vector3<f64>> = cloud
            .iter()
            .map(|p| inverse * (p.coords.cast::<f64>() - pose.translation))
            .filter(|o| (0..3).all(|a| o[a].abs() < reach[a]))
            .collect();
        if local.len() < MIN_POINTS {
            return *pose;
        }
        // The k-th smallest and largest of n: at most k points lie beyond either.
        let k = ((local.len() - 1) as f64 * self.quantile).round() as usize;
        let (mut low, mut high) = (-half, half);
        let mut axis: Vec<f64> = Vec::with_capacity(local.len());
        for a in 0..3 {
            axis.clear();
            axis.extend(local.iter().map(|o| o[a]));
            let (_, lo, _) = axis.select_nth_unstable_by(k, f64::total_cmp);
            low[a] = low[a].min(*lo);
            let (_, hi, _) = axis.select_nth_unstable_by(local.len() - 1 - k, f64::total_cmp);
            high[a] = high[a].max(*hi);
        }
        PoseEstimate { rotation: pose.rotation, translation: pose.translation + pose.rotation * ((low + high) / 2.0), size: high - low }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};

    fn pose() -> PoseEstimate {
        PoseEstimate {
            rotation: Rotation3::from_euler_angles(0.3, -0.7, 0.2).into_inner(),
            translation: Vector3::new(0.05, -0.02, 0.8),
            size: Vector3::new(0.10, 0.20, 0.10),
        }
    }

    /// Points on a grid over the box `[lo, hi]` in the object frame of `p`, in the camera frame.
    fn grid(p: &PoseEstimate, lo: Vector3<f64>, hi: Vector3<f64>) -> Vec<Point3<f32>> {
        let mut out = Vec::new();
        for i in 0..=10 {
            for j in 0..=10 {
                for k in 0..=4 {
                    let f = Vector3::new(i as f64 / 10.0, j as f64 / 10.0, k as f64 / 4.0);
                    let o = lo + (hi - lo).component_mul(&f);
                    out.push(Point3::from((p.rotation * o + p.translation).cast::<f32>()));
                }
            }
        }
        out
    }

    const ROBUST: Extent = Extent { quantile: 0.02, gate: 1.3 };

    #[test]
    fn a_box_the_points_stick_out_of_grows_on_that_side_only() {
        let p = pose();
        // The object reaches 2 cm beyond the box's +x face; every other face holds.
        let cloud = grid(&p, Vector3::new(-0.05, -0.1, -0.05), Vector3::new(0.07, 0.1, 0.05));
        let q = Extent { quantile: 0.0, gate: 1.5 }.contain(&cloud, &p);
        assert!((q.size - Vector3::new(0.12, 0.20, 0.10)).norm() < 1e-6, "{:?}", q.size);
        let shift = p.rotation.transpose() * (q.translation - p.translation);
        assert!((shift - Vector3::new(0.01, 0.0, 0.0)).norm() < 1e-6, "{shift:?}");
        assert_eq!(q.rotation, p.rotation);
    }

    #[test]
    fn a_box_that_holds_its_points_is_never_shrunk() {
        let p = pose();
        // One side of a smaller object seen: nothing says where the rest ends.
        let cloud = grid(&p, Vector3::new(-0.02, -0.05, -0.045), Vector3::new(0.03, 0.05, -0.04));
        assert_eq!(ROBUST.contain(&cloud, &p), p);
    }

    #[test]
    fn stray_points_below_the_quantile_or_beyond_the_gate_move_no_face() {
        let p = pose();
        let mut cloud = grid(&p, Vector3::new(-0.05, -0.1, -0.05), Vector3::new(0.05, 0.1, 0.05));
        let n = cloud.len();
        // 1 % of the points 1 cm beyond the +z face (flying pixels), and a background
        // cluster far beyond the gate.
        let out = |o: Vector3<f64>| Point3::from((p.rotation * o + p.translation).cast::<f32>());
        cloud.extend((0..n / 100).map(|_| out(Vector3::new(0.0, 0.0, 0.06))));
        cloud.extend((0..n).map(|_| out(Vector3::new(0.0, 0.0, 0.2))));
        let q = ROBUST.contain(&cloud, &p);
        // Points on the faces may lie beyond them by the f32 rounding of the camera frame.
        assert!((q.size - p.size).norm() < 1e-6 && (q.translation - p.translation).norm() < 1e-6, "{q:?}");
    }

    #[test]
    fn too_few_points_or_a_broken_pose_leave_the_pose_as_it_is() {
        let p = pose();
        let few = grid(&p, Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.07, 0.0, 0.0))[..MIN_POINTS - 1].to_vec();
        assert_eq!(ROBUST.contain(&few, &p), p);
        let broken = PoseEstimate { rotation: Matrix3::from_element(f64::NAN), ..p };
        let cloud = grid(&p, Vector3::new(-0.05, -0.1, -0.05), Vector3::new(0.09, 0.1, 0.05));
        assert!(ROBUST.contain(&cloud, &broken).rotation[0].is_nan());
        let flat = PoseEstimate { size: Vector3::new(0.1, 0.0, 0.1), ..p };
        assert_eq!(ROBUST.contain(&cloud, &flat), flat);
        let mut nan_cloud = cloud.clone();
        nan_cloud.push(Point3::new(f32::NAN, 0.0, 0.0));
        assert_eq!(ROBUST.contain(&nan_cloud, &p), ROBUST.contain(&cloud, &p), "a non-finite point is no point");
    }

    #[test]
    fn settings_out_of_range_are_refused() {
        assert!(ROBUST.check().is_ok());
        for bad in [Extent { quantile: -0.1, ..ROBUST }, Extent { quantile: 0.3, ..ROBUST }, Extent { gate: 0.9, ..ROBUST }, Extent { gate: f64::NAN, ..ROBUST }] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }
}
