//! The refiner: ball sampling of observed points, category priors, focalization,
//! the pose update and N iterations, batched over the detections of a frame.
//!
//! Its API speaks nalgebra; tensors live only inside.
//!
//! API CONTRACT (owned by the refiner work; replay, node, ICP and eval code against it):
//! `Detection`, `RefineOptions`, `Refinement`, `RefineError`, `PoseRefiner`.

pub mod align;
pub mod chain;
pub mod extent;
pub mod fit;
pub mod gains;
mod georef;
pub mod parity;
pub mod sampling;
pub mod select;
pub mod update;

pub use fit::Fit;
pub use georef::{load_network, GeoRefRefiner, HeadStep, SampledInput, SampledTrajectory};

use crate::geometry::{Camera, Category, PoseEstimate};
use crate::status::StatusCode;
use nalgebra::Point3;

/// One detection to refine: its initial estimate and its segmented cloud (camera frame, m).
#[derive(Debug, Clone)]
pub struct Detection {
    /// The detection id (`Detection3D.id`), carried through to every output.
    pub id: String,
    /// The class name as received (unknown names fail that detection only).
    pub class: String,
    /// The initial pose and size.
    pub initial: PoseEstimate,
    /// The object's observed points; non-finite points are dropped and counted.
    pub points: Vec<Point3<f32>>,
}

/// Per-call options (the node changes them between frames).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Refinement steps (the release uses 4).
    pub iterations: usize,
    /// Seed of the ball sampling; with the same seed the result is reproducible.
    pub seed: u64,
    /// The number of the first step run, which picks its step gains ([`gains`]): 1 for a
    /// detection; a tracked cloud continues its id's chain of steps on nearly the same
    /// evidence, so it takes the gains of the steps after the detection's.
    pub first_step: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions { iterations: 4, seed: 0, first_step: 1 }
    }
}

/// A successful refinement.
#[derive(Debug, Clone)]
pub struct Refinement {
    /// The detection id.
    pub id: String,
    /// The category the class name resolved to.
    pub category: Category,
    /// `trajectory[0]` is the (sanitized) initial estimate, `trajectory[i]` the estimate
    /// after step i; the last entry is the refined pose.
    pub trajectory: Vec<PoseEstimate>,
    /// `fit[i]` is how well `trajectory[i]` explains the observed points the refiner
    /// used ([`fit::fit`] against the category prior): the per-detection confidence.
    pub fit: Vec<Fit>,
    /// Points received (before dropping non-finite ones).
    pub points_in: usize,
    /// How many of them were dropped as non-finite.
    pub points_dropped: usize,
}

/// Why one detection could not be refined (the rest of its batch still is).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason}")]
pub struct RefineError {
    /// The detection id.
    pub id: String,
    /// The status reported for it.
    pub code: StatusCode,
    /// A human-readable reason (logged and published).
    pub reason: String,
}

/// Anything that refines a frame's detections: GeoReF, or the ICP baseline.
pub trait PoseRefiner: Send + Sync {
    /// A short name for logs and tables (`georef`, `icp`).
    fn name(&self) -> &str;
    /// Refines all detections of one frame together; one result per input, in order.
    fn refine_batch(
        &self,
        camera: &Camera,
        detections: &[Detection],
        options: &RefineOptions,
    ) -> Vec<Result<Refinement, RefineError>>;
}

impl<R: PoseRefiner + ?Sized> PoseRefiner for Box<R> {
    fn name(&self) -> &str {
        (**self).name()
    }

    fn refine_batch(&self, camera: &Camera, detections: &[Detection], options: &RefineOptions) -> Vec<Result<Refinement, RefineError>> {
        (**self).refine_batch(camera, detections, options)
    }
}
