//! One refiner after another (`--method georef+icp`): the second starts from the first's
//! refined pose, and a detection's trajectory is the first's steps followed by the
//! second's. GeoReF brings a rough estimate into the range where ICP converges; ICP then
//! fits the instance's visible surface to the prior, which finds what the network misses
//! on some categories (a mug's handle, a laptop's lid: README, "Results").

use super::{Detection, PoseRefiner, RefineError, RefineOptions, Refinement};
use crate::geometry::Camera;

/// `first`, then `second` for `second_iterations` steps.
pub struct Chain<A, B> {
    first: A,
    second: B,
    second_iterations: usize,
    name: String,
}

impl<A: PoseRefiner, B: PoseRefiner> Chain<A, B> {
    /// Runs `first` with the caller's options, then `second_iterations` steps of `second`.
    pub fn new(first: A, second: B, second_iterations: usize) -> Chain<A, B> {
        let name = format!("{}+{}", first.name(), second.name());
        Chain { first, second, second_iterations, name }
    }
}

impl<A: PoseRefiner, B: PoseRefiner> PoseRefiner for Chain<A, B> {
    fn name(&self) -> &str {
        &self.name
    }

    fn refine_batch(&self, camera: &Camera, detections: &[Detection], options: &RefineOptions) -> Vec<Result<Refinement, RefineError>> {
        let mut out = self.first.refine_batch(camera, detections, options);
        // Only the detections the first refined go on; the others keep their failure.
        let (indices, seeded): (Vec<usize>, Vec<Detection>) = out
            .iter()
            .zip(detections)
            .enumerate()
            .filter_map(|(i, (r, d))| {
                let r = r.as_ref().ok()?;
                let initial = *r.trajectory.last()?;
                Some((i, Detection { initial, ..d.clone() }))
            })
            .unzip();
        if seeded.is_empty() || self.second_iterations == 0 {
            return out;
        }
        let second = self.second.refine_batch(camera, &seeded, &RefineOptions { iterations: self.second_iterations, ..*options });
        for (i, res) in indices.into_iter().zip(second) {
            match (res, &mut out[i]) {
                (Ok(more), Ok(r)) => {
                    // The second's step 0 is the first's last pose, already in the trajectory.
                    r.trajectory.extend(more.trajectory.into_iter().skip(1));
                    r.fit.extend(more.fit.into_iter().skip(1));
                }
                (Err(e), slot) => *slot = Err(e),
                (Ok(_), Err(_)) => {}
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Category, PoseEstimate};
    use crate::refine::Fit;
    use crate::status::StatusCode;
    use nalgebra::{Matrix3, Vector3};

    /// Moves x by `dx` per step; fails detections whose id starts with `fail`.
    struct Shift {
        dx: f64,
        fail: &'static str,
    }

    impl PoseRefiner for Shift {
        fn name(&self) -> &str {
            if self.dx > 0.0 { "right" } else { "left" }
        }

        fn refine_batch(&self, _: &Camera, detections: &[Detection], options: &RefineOptions) -> Vec<Result<Refinement, RefineError>> {
            detections
                .iter()
                .map(|d| {
                    if d.id.starts_with(self.fail) {
                        return Err(RefineError { id: d.id.clone(), code: StatusCode::Internal, reason: self.name().into() });
                    }
                    let trajectory: Vec<PoseEstimate> = (0..=options.iterations)
                        .map(|k| PoseEstimate { translation: d.initial.translation + Vector3::x() * self.dx * k as f64, ..d.initial })
                        .collect();
                    let fit = vec![Fit { inlier_fraction: 0.5, mean_distance_m: 0.01 }; trajectory.len()];
                    Ok(Refinement { id: d.id.clone(), category: Category::Mug, trajectory, fit, points_in: 0, points_dropped: 0 })
                })
                .collect()
        }
    }

    fn det(id: &str) -> Detection {
        let initial = PoseEstimate { rotation: Matrix3::identity(), translation: Vector3::new(0.0, 0.0, 1.0), size: Vector3::repeat(0.1) };
        Detection { id: id.into(), class: "mug".into(), initial, points: Vec::new() }
    }

    #[test]
    fn the_second_continues_from_the_first_and_failures_stay_failures() {
        let chain = Chain::new(Shift { dx: 1.0, fail: "a" }, Shift { dx: -0.25, fail: "b" }, 2);
        assert_eq!(chain.name(), "right+left");
        let out = chain.refine_batch(&Camera::REAL275, &[det("ok"), det("a1"), det("b1")], &RefineOptions { iterations: 3, seed: 0, first_step: 1 });
        let ok = out[0].as_ref().unwrap();
        let xs: Vec<f64> = ok.trajectory.iter().map(|p| p.translation.x).collect();
        assert_eq!(xs, [0.0, 1.0, 2.0, 3.0, 2.75, 2.5]);
        assert_eq!(ok.fit.len(), ok.trajectory.len());
        assert_eq!(out[1].as_ref().unwrap_err().reason, "right", "the first's failure is kept");
        assert_eq!(out[2].as_ref().unwrap_err().reason, "left", "the second's failure replaces the first's result");
    }
}
