//! One training sample (an observed cloud with its ground truth) and the batch of
//! network inputs built from several of them.

use super::loss::Target;
use super::noise::{Augment, InitNoise};
use super::pose::PoseBatch;
use crate::geometry::{Category, PoseEstimate};
use crate::priors::Priors;
use crate::refine::sampling::ball_sample;
use candle_core::{Device, Tensor};
use nalgebra::{Point3, Vector3};
use rand::Rng;

/// An observed object cloud with its ground truth.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The object's category.
    pub category: Category,
    /// Symmetric about its y axis in this view (bottle, bowl, can; a mug whose
    /// handle is not visible).
    pub symmetric: bool,
    /// The segmented points (camera frame, metres), outliers included.
    pub points: Vec<Point3<f32>>,
    /// The true pose and size.
    pub gt: PoseEstimate,
}

/// The tensors of one batch: inputs, initial estimate and targets.
#[derive(Debug, Clone)]
pub struct Batch {
    /// (B, N, 3) sampled observed points, camera frame.
    pub observed: Tensor,
    /// (B, N, 3) prior points, unit box.
    pub prior_unit: Tensor,
    /// The initial estimate.
    pub initial: PoseBatch,
    /// The ground truth.
    pub target: Target,
    /// Categories, for per-category reports.
    pub categories: Vec<Category>,
}

/// Why a batch could not be built.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    /// A category has no prior, or one with fewer than N points.
    #[error("the prior for {0} is missing or has fewer than {1} points")]
    Prior(Category, usize),
    /// A sample's cloud is empty.
    #[error("a {0} sample has an empty cloud")]
    EmptyCloud(Category),
    /// Tensor construction failed.
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
}

/// Builds a batch: each sample is augmented (training) or not (evaluation), gets an
/// initial pose around its ground truth, and N points ball-sampled around that
/// initial pose exactly as the refiner does at test time.
#[allow(clippy::too_many_arguments)]
pub fn make_batch<R: Rng + ?Sized>(
    samples: &[Sample],
    initial: Option<&[PoseEstimate]>,
    priors: &Priors,
    n: usize,
    noise: &InitNoise,
    augment: &Augment,
    rng: &mut R,
    device: &Device,
) -> Result<Batch, BatchError> {
    let b = samples.len();
    let mut obs = Vec::with_capacity(b * n * 3);
    let mut pri = Vec::with_capacity(b * n * 3);
    let (mut r0, mut t0, mut s0) = (Vec::with_capacity(b), Vec::with_capacity(b), Vec::with_capacity(b));
    let (mut rg, mut tg, mut sg) = (Vec::with_capacity(b), Vec::with_capacity(b), Vec::with_capacity(b));
    for (i, s) in samples.iter().enumerate() {
        let prior = priors.get(s.category).filter(|p| p.len() >= n).ok_or(BatchError::Prior(s.category, n))?;
        let mut points = s.points.clone();
        let mut gt = s.gt;
        augment.apply(&mut points, &mut gt, rng);
        let init = match initial {
            Some(v) => v[i],
            None => noise.sample(&gt, s.category, rng),
        };
        let sampled = ball_sample(&points, &init.translation, &init.size, n, rng)
            .ok_or(BatchError::EmptyCloud(s.category))?;
        obs.extend(sampled.points.iter().flat_map(|p| [p.x, p.y, p.z]));
        pri.extend(prior[..n].iter().flat_map(|p| [p.x, p.y, p.z]));
        r0.push(init.rotation);
        t0.push(init.translation);
        s0.push(init.size);
        rg.push(gt.rotation);
        tg.push(gt.translation);
        sg.push(gt.size);
    }
    let flat = |v: &[Vector3<f64>]| v.iter().flat_map(|x| x.iter().map(|&c| c as f32)).collect::<Vec<f32>>();
    Ok(Batch {
        observed: Tensor::from_vec(obs, (b, n, 3), device)?,
        prior_unit: Tensor::from_vec(pri, (b, n, 3), device)?,
        initial: PoseBatch::from_nalgebra(&r0, &t0, &s0, device)?,
        target: Target {
            rotation: rg,
            translation: Tensor::from_vec(flat(&tg), (b, 3), device)?,
            size: Tensor::from_vec(flat(&sg), (b, 3), device)?,
            symmetric: samples.iter().map(|s| s.symmetric).collect(),
        },
        categories: samples.iter().map(|s| s.category).collect(),
    })
}
