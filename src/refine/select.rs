//! Iterates that cannot run away: after every step the refiner keeps the estimate that
//! explains the observed cloud best so far ([`Fit`]), unless the newest one is within a
//! margin of it. The network's chain of steps is unchanged (each step still starts from
//! the network's own previous output, as in training); only what is reported changes.

use super::{Detection, Fit, PoseRefiner, RefineError, RefineOptions, Refinement};
use crate::geometry::Camera;

/// The default margin: a later iterate is kept unless it has this share of inlier points
/// fewer than the best so far (at 128 points, 3 points).
pub const DEFAULT_MARGIN: f32 = 0.025;

/// Whether `candidate` should replace `best` (the later iterate wins ties and near-ties:
/// the network is usually right, the fit only guards against steps that make it worse).
pub fn later_is_kept(best: &Fit, candidate: &Fit, margin: f32) -> bool {
    candidate.inlier_fraction + margin >= best.inlier_fraction
}

/// Rewrites `r` so that `trajectory[i]` is the estimate reported after step i: the
/// newest iterate, or an earlier one (the initial estimate included) whose fit is
/// better by more than `margin`. `fit` follows the chosen estimates.
pub fn keep_best_fit(r: &mut Refinement, margin: f32) {
    let (Some(&first), Some(&first_fit)) = (r.trajectory.first(), r.fit.first()) else { return };
    let mut best = (first, first_fit);
    for (pose, fit) in r.trajectory.iter_mut().zip(r.fit.iter_mut()).skip(1) {
        if later_is_kept(&best.1, fit, margin) {
            best = (*pose, *fit);
        } else {
            *pose = best.0;
            *fit = best.1;
        }
    }
}

/// A refiner whose reported iterates never fit the observation worse than an earlier
/// one by more than a margin (see [`keep_best_fit`]).
pub struct KeepBestFit<R> {
    inner: R,
    margin: f32,
}

impl<R: PoseRefiner> KeepBestFit<R> {
    /// Wraps `inner` with the given margin (share of inlier points, 0–1).
    pub fn new(inner: R, margin: f32) -> KeepBestFit<R> {
        KeepBestFit { inner, margin }
    }

    /// The wrapped refiner.
    pub fn inner(&self) -> &R {
        &self.inner
    }
}

impl<R: PoseRefiner> PoseRefiner for KeepBestFit<R> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn refine_batch(&self, camera: &Camera, detections: &[Detection], options: &RefineOptions) -> Vec<Result<Refinement, RefineError>> {
        let mut out = self.inner.refine_batch(camera, detections, options);
        for r in out.iter_mut().flatten() {
            keep_best_fit(r, self.margin);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Category, PoseEstimate};
    use nalgebra::{Matrix3, Vector3};

    fn at(x: f64) -> PoseEstimate {
        PoseEstimate { rotation: Matrix3::identity(), translation: Vector3::new(x, 0.0, 1.0), size: Vector3::repeat(0.1) }
    }

    fn fit(f: f32) -> Fit {
        Fit { inlier_fraction: f, mean_distance_m: 0.01 }
    }

    #[test]
    fn a_step_that_fits_worse_is_replaced_by_the_best_so_far() {
        let mut r = Refinement {
            id: "a".into(),
            category: Category::Laptop,
            trajectory: vec![at(0.0), at(1.0), at(2.0), at(3.0), at(4.0)],
            fit: vec![fit(0.5), fit(0.8), fit(0.79), fit(0.6), fit(0.9)],
            points_in: 10,
            points_dropped: 0,
        };
        keep_best_fit(&mut r, 0.025);
        let xs: Vec<f64> = r.trajectory.iter().map(|p| p.translation.x).collect();
        // Step 2 is within the margin of step 1 (kept); step 3 is worse (step 2 reported);
        // step 4 is better than all (kept).
        assert_eq!(xs, vec![0.0, 1.0, 2.0, 2.0, 4.0]);
        assert_eq!(r.fit[3], fit(0.79));
    }

    #[test]
    fn the_initial_estimate_is_a_candidate() {
        let mut r = Refinement {
            id: "a".into(),
            category: Category::Camera,
            trajectory: vec![at(0.0), at(1.0)],
            fit: vec![fit(0.9), fit(0.5)],
            points_in: 10,
            points_dropped: 0,
        };
        keep_best_fit(&mut r, 0.025);
        assert_eq!(r.trajectory[1].translation.x, 0.0);
    }
}
