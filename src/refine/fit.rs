//! The geometric consistency of a pose with its observed cloud: how many observed
//! points lie on the category prior's surface once the prior is scaled and placed by
//! the pose. A fit, not a probability: a wrong pose of a shape that looks the same
//! from that side (a can turned about its axis) fits as well as the right one.

use crate::geometry::PoseEstimate;
use nalgebra::Vector3;

/// An observed point within this distance (metres) of the placed prior counts as an inlier.
pub const INLIER_DISTANCE_M: f32 = 0.01;

/// Distances are capped here (metres) before averaging, so that a few background points
/// in a leaky mask do not dominate the mean.
pub const DISTANCE_CAP_M: f32 = 0.03;

/// How well a pose explains the observed points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Share of the observed points within [`INLIER_DISTANCE_M`] of the placed prior (0–1).
    pub inlier_fraction: f32,
    /// Mean distance (metres) of the observed points to the placed prior, each capped at
    /// [`DISTANCE_CAP_M`].
    pub mean_distance_m: f32,
}

impl Fit {
    /// The fit of no point at all: nothing is explained.
    pub const NONE: Fit = Fit { inlier_fraction: 0.0, mean_distance_m: DISTANCE_CAP_M };
}

/// The fit of `pose` to `observed` (camera frame, metres) with the category prior
/// `prior` (object frame, unit box per axis): one-sided, observed → prior, because a
/// camera sees one side of the object and the prior has all of them.
pub fn fit(observed: &[Vector3<f32>], prior: &[Vector3<f32>], pose: &PoseEstimate) -> Fit {
    if observed.is_empty() || prior.is_empty() {
        return Fit::NONE;
    }
    // Split by axis and padded to whole blocks far away, so that the nearest-point scan
    // runs over independent lanes (the compiler keeps one running minimum per lane).
    const LANES: usize = 16;
    let padded = prior.len().div_ceil(LANES) * LANES;
    let mut axes = [vec![f32::MAX.sqrt(); padded], vec![0f32; padded], vec![0f32; padded]];
    for (j, p) in prior.iter().enumerate() {
        let q = (pose.rotation * pose.size.component_mul(&p.cast::<f64>()) + pose.translation).cast::<f32>();
        for (a, axis) in axes.iter_mut().enumerate() {
            axis[j] = q[a];
        }
    }
    let [xs, ys, zs] = &axes;
    let cap2 = DISTANCE_CAP_M * DISTANCE_CAP_M;
    let in2 = INLIER_DISTANCE_M * INLIER_DISTANCE_M;
    let (mut inliers, mut sum) = (0usize, 0.0f64);
    for o in observed {
        // Brute force: 128 × 1024 squared distances are a few µs vectorised, below a
        // kd-tree's build cost.
        let mut lane_min = [cap2; LANES];
        for ((bx, by), bz) in xs.chunks_exact(LANES).zip(ys.chunks_exact(LANES)).zip(zs.chunks_exact(LANES)) {
            for t in 0..LANES {
                let (dx, dy, dz) = (bx[t] - o.x, by[t] - o.y, bz[t] - o.z);
                lane_min[t] = lane_min[t].min(dx * dx + dy * dy + dz * dz);
            }
        }
        let d2 = lane_min.iter().copied().fold(cap2, f32::min);
        inliers += usize::from(d2 <= in2);
        sum += f64::from(d2.sqrt());
    }
    let n = observed.len() as f64;
    Fit { inlier_fraction: (inliers as f64 / n) as f32, mean_distance_m: (sum / n) as f32 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};

    fn unit_sphere(n: usize) -> Vec<Vector3<f32>> {
        // A Fibonacci sphere of radius 0.5: a prior in the unit box.
        (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f32 + 0.5) / n as f32;
                let r = (1.0 - y * y).sqrt();
                let phi = i as f32 * 2.399_963;
                0.5 * Vector3::new(r * phi.cos(), y, r * phi.sin())
            })
            .collect()
    }

    fn pose(t: Vector3<f64>, s: f64) -> PoseEstimate {
        PoseEstimate { rotation: Matrix3::identity(), translation: t, size: Vector3::repeat(s) }
    }

    #[test]
    fn the_true_pose_fits_and_a_shifted_one_does_not() {
        let prior = unit_sphere(1024);
        let truth = pose(Vector3::new(0.0, 0.0, 0.7), 0.2);
        // The visible half (facing the camera: z below the centre), from a denser sampling.
        let observed: Vec<Vector3<f32>> = unit_sphere(4000)
            .iter()
            .filter(|p| p.z < 0.0)
            .step_by(15)
            .map(|p| (p * 0.2 + Vector3::new(0.0, 0.0, 0.7)).cast())
            .collect();
        let good = fit(&observed, &prior, &truth);
        assert!(good.inlier_fraction > 0.99, "{good:?}");
        assert!(good.mean_distance_m < 0.005, "{good:?}");
        let off = fit(&observed, &prior, &pose(Vector3::new(0.03, 0.0, 0.7), 0.2));
        assert!(off.inlier_fraction < 0.7 && off.mean_distance_m > 2.0 * good.mean_distance_m, "{off:?}");
        let far = fit(&observed, &prior, &pose(Vector3::new(0.0, 0.0, 1.7), 0.2));
        assert_eq!(far.inlier_fraction, 0.0);
        assert!((far.mean_distance_m - DISTANCE_CAP_M).abs() < 1e-6);
    }

    #[test]
    fn rotation_moves_the_prior_with_the_pose() {
        // An elongated prior (a rod along y): turned by 90°, the same points no longer fit.
        let prior: Vec<Vector3<f32>> = (0..200).map(|i| Vector3::new(0.0, i as f32 / 199.0 - 0.5, 0.0)).collect();
        let observed: Vec<Vector3<f32>> = (0..50).map(|i| Vector3::new(0.0, 0.2 * (i as f32 / 49.0 - 0.5), 1.0)).collect();
        let mut p = pose(Vector3::new(0.0, 0.0, 1.0), 0.2);
        assert!(fit(&observed, &prior, &p).inlier_fraction > 0.99);
        p.rotation = *Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2).matrix();
        assert!(fit(&observed, &prior, &p).inlier_fraction < 0.2);
    }

    #[test]
    fn empty_inputs_explain_nothing() {
        let p = pose(Vector3::new(0.0, 0.0, 1.0), 0.2);
        assert_eq!(fit(&[], &unit_sphere(10), &p), Fit::NONE);
        assert_eq!(fit(&[Vector3::zeros()], &[], &p), Fit::NONE);
    }
}
