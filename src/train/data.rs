//! Training samples from the synthetic scene generator on the *train* split: whole
//! rendered frames (table, neighbours, occlusion, sensor and mask noise), so each
//! object's cloud carries the outliers the benchmark's clouds carry.

use super::batch::Sample;
use super::trainer::SampleSource;
use crate::geometry::{Category, PoseEstimate};
use crate::synth::{SceneConfig, SceneGenerator, SceneObject, Split};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Whether an object is symmetric about its y axis in this view.
pub fn is_symmetric(category: Category, handle_visible: Option<bool>) -> bool {
    category.is_y_symmetric() || (category == Category::Mug && handle_visible == Some(false))
}

/// A training sample of a scene object.
pub fn sample_of(o: &SceneObject) -> Sample {
    Sample {
        category: o.category,
        symmetric: is_symmetric(o.category, o.handle_visible),
        points: o.points.clone(),
        gt: o.gt,
    }
}

/// Samples drawn from a fixed pool of frames of a train-split scene generator; a
/// frame is rendered the first time it is drawn and kept, so later epochs over the
/// pool cost only the augmentation.
pub struct SceneSource {
    generator: SceneGenerator,
    pool: u64,
    cache: Mutex<HashMap<u64, Arc<Vec<Sample>>>>,
}

/// Why a scene source could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// Training must never see a test instance.
    #[error("training data must come from the train split, not {0}")]
    NotTrainSplit(Split),
    /// The pool must hold at least one frame.
    #[error("the frame pool must hold at least one frame")]
    EmptyPool,
    /// The generator refused the config.
    #[error(transparent)]
    Scene(#[from] crate::synth::SceneError),
}

impl SceneSource {
    /// A source over frames `0..pool` of `generator`, which must draw from the train split.
    pub fn new(generator: SceneGenerator, pool: u64) -> Result<SceneSource, SourceError> {
        if generator.config().split != Split::Train {
            return Err(SourceError::NotTrainSplit(generator.config().split));
        }
        if pool == 0 {
            return Err(SourceError::EmptyPool);
        }
        Ok(SceneSource { generator, pool, cache: Mutex::new(HashMap::new()) })
    }

    fn frame_samples(&self, index: u64) -> Arc<Vec<Sample>> {
        if let Some(s) = self.cache.lock().ok().and_then(|c| c.get(&index).cloned()) {
            return s;
        }
        let frame = self.generator.frame(index);
        let samples = Arc::new(frame.objects.iter().map(sample_of).collect::<Vec<_>>());
        if let Ok(mut c) = self.cache.lock() {
            c.insert(index, samples.clone());
        }
        samples
    }
}

impl SampleSource for SceneSource {
    fn draw(&self, rng: &mut ChaCha8Rng) -> anyhow::Result<Sample> {
        // A frame can lose all its objects to occlusion; a few redraws always find one.
        for _ in 0..100 {
            let samples = self.frame_samples(rng.random_range(0..self.pool));
            if !samples.is_empty() {
                return Ok(samples[rng.random_range(0..samples.len())].clone());
            }
        }
        anyhow::bail!("100 frames in a row had no usable object; check the scene config")
    }
}

/// The held-out objects of `count` frames of a train-split generator with another
/// seed (new views of the train instances), with the generator's SPD-like initial
/// poses, i.e. the benchmark's noise model.
pub fn held_out_objects(config: &SceneConfig, library: &crate::synth::ModelLibrary, frames: u64) -> Result<Vec<(Sample, PoseEstimate)>, SourceError> {
    if config.split != Split::Train {
        return Err(SourceError::NotTrainSplit(config.split));
    }
    let generator = SceneGenerator::new(library, config.clone())?;
    Ok((0..frames)
        .flat_map(|i| generator.frame(i).objects)
        .map(|o| (sample_of(&o), o.initial))
        .collect())
}

/// The sensor and segmentation models training mixes with the benchmark's defaults, so
/// that the network does not fit one renderer's clouds: a noisier time-of-flight-like
/// sensor (twice the depth noise, flying pixels and 1 mm steps at edges, more holes,
/// masks that leak up to 6 px), a cleaner stereo-like one (half the noise, 1 mm steps,
/// eroded masks) and a leaky detector (masks dilated by up to 8 px and shifted by up to
/// 5 px, some flying pixels). `base` is the default model itself, listed first.
pub fn sensor_variants(base: &SceneConfig) -> Vec<SceneConfig> {
    let mut noisy = base.clone();
    noisy.sensor.depth_sigma_base_m *= 2.0;
    noisy.sensor.depth_sigma_quad *= 2.0;
    noisy.sensor.dropout = 0.05;
    noisy.sensor.edge_dropout = 0.8;
    noisy.sensor.flying_pixel_prob = 0.5;
    noisy.sensor.quantization_m = 0.001;
    noisy.mask.dilate_prob = 0.7;
    noisy.mask.dilate_max_px = 6;
    noisy.mask.shift_max_px = 4;
    let mut clean = base.clone();
    clean.sensor.depth_sigma_base_m *= 0.5;
    clean.sensor.depth_sigma_quad *= 0.5;
    clean.sensor.dropout = 0.01;
    clean.sensor.edge_dropout = 0.3;
    clean.sensor.quantization_m = 0.001;
    clean.mask.dilate_prob = 0.3;
    clean.mask.erode_prob = 0.5;
    clean.mask.erode_max_px = 3;
    let mut leaky = base.clone();
    leaky.sensor.flying_pixel_prob = 0.2;
    leaky.mask.dilate_prob = 0.9;
    leaky.mask.dilate_max_px = 8;
    leaky.mask.shift_prob = 0.7;
    leaky.mask.shift_max_px = 5;
    vec![base.clone(), noisy, clean, leaky]
}

/// What training renders: the sensor variants' pools, category-weighted.
pub type RenderedScenes = CategoryWeighted<Mixture<SceneSource>>;

/// Draws from one of several sources, chosen uniformly per sample.
pub struct Mixture<S> {
    sources: Vec<S>,
}

impl<S: SampleSource> Mixture<S> {
    /// A mixture of `sources` (at least one).
    pub fn new(sources: Vec<S>) -> Result<Mixture<S>, SourceError> {
        if sources.is_empty() {
            return Err(SourceError::EmptyPool);
        }
        Ok(Mixture { sources })
    }
}

impl<S: SampleSource> SampleSource for Mixture<S> {
    fn draw(&self, rng: &mut ChaCha8Rng) -> anyhow::Result<Sample> {
        self.sources[rng.random_range(0..self.sources.len())].draw(rng)
    }
}

/// Draws categories in proportion to weights, by rejection from another source: the
/// non-symmetric categories (camera, laptop, mug) carry the rotation the symmetric ones
/// lack, and weighting them up shows the rotation heads more of it.
pub struct CategoryWeighted<S> {
    inner: S,
    /// Acceptance probability per category index (the weights over their maximum).
    accept: [f64; 6],
}

impl<S: SampleSource> CategoryWeighted<S> {
    /// `weights` by category; a category not named keeps weight 1. Weights must be
    /// finite, non-negative and not all zero.
    pub fn new(inner: S, weights: &[(Category, f64)]) -> anyhow::Result<CategoryWeighted<S>> {
        let mut w = [1.0f64; 6];
        for &(c, v) in weights {
            anyhow::ensure!(v.is_finite() && v >= 0.0, "category weight {c}={v} must be finite and non-negative");
            w[c.index()] = v;
        }
        let max = w.iter().copied().fold(0.0, f64::max);
        anyhow::ensure!(max > 0.0, "category weights must not all be zero");
        Ok(CategoryWeighted { inner, accept: w.map(|v| v / max) })
    }
}

impl<S: SampleSource> SampleSource for CategoryWeighted<S> {
    fn draw(&self, rng: &mut ChaCha8Rng) -> anyhow::Result<Sample> {
        for _ in 0..1000 {
            let s = self.inner.draw(rng)?;
            if rng.random::<f64>() < self.accept[s.category.index()] {
                return Ok(s);
            }
        }
        anyhow::bail!("1000 draws in a row were rejected by the category weights; check them")
    }
}
