//! What a run trains on: rendered scenes, recorded bags, or a mix of both.

use super::bags::BagSet;
use super::batch::Sample;
use super::data::RenderedScenes;
use super::trainer::SampleSource;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The training data of a run.
pub enum TrainingData {
    /// Rendered views of the train instances only.
    Scenes(RenderedScenes),
    /// Recorded bags only.
    Bags(BagSet),
    /// Bags, with a share of the draws from rendered scenes.
    Mixed {
        /// The recorded samples.
        bags: BagSet,
        /// The rendered ones.
        scenes: RenderedScenes,
        /// The fraction of draws (in (0, 1)) that are rendered.
        synthetic_share: f64,
    },
}

/// Why a mix cannot be built.
#[derive(Debug, thiserror::Error)]
#[error("the synthetic share must lie in [0, 1], not {0}")]
pub struct ShareError(pub f64);

impl TrainingData {
    /// Bags mixed with rendered scenes, `synthetic_share` of the draws rendered: 0 is
    /// bags only, 1 scenes only.
    pub fn mixed(bags: BagSet, scenes: RenderedScenes, synthetic_share: f64) -> Result<TrainingData, ShareError> {
        if !(0.0..=1.0).contains(&synthetic_share) {
            return Err(ShareError(synthetic_share));
        }
        Ok(if synthetic_share == 0.0 {
            TrainingData::Bags(bags)
        } else if synthetic_share == 1.0 {
            TrainingData::Scenes(scenes)
        } else {
            TrainingData::Mixed { bags, scenes, synthetic_share }
        })
    }

    /// The bags, when the run trains on any.
    pub fn bags(&self) -> Option<&BagSet> {
        match self {
            TrainingData::Scenes(_) => None,
            TrainingData::Bags(b) | TrainingData::Mixed { bags: b, .. } => Some(b),
        }
    }
}

impl SampleSource for TrainingData {
    fn draw(&self, rng: &mut ChaCha8Rng) -> anyhow::Result<Sample> {
        match self {
            TrainingData::Scenes(s) => s.draw(rng),
            TrainingData::Bags(b) => b.draw(rng),
            TrainingData::Mixed { bags, scenes, synthetic_share } => {
                if rng.random::<f64>() < *synthetic_share {
                    scenes.draw(rng)
                } else {
                    bags.draw(rng)
                }
            }
        }
    }
}
