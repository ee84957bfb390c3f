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
