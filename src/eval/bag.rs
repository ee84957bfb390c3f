//! Frames to score from a bag: ground truth and predictions as Detection3DArray topics,
//! paired by header stamp.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use super::detections::{frame_from_arrays, DetectionError};
use super::FrameEval;
use crate::bag::{BagError, BagInput, Damage};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::vision_msgs::Detection3DArray;

/// What a bag holds for scoring.
#[derive(Debug)]
pub struct BagFrames {
    /// One frame per ground-truth stamp, in stamp order; a stamp without predictions is
    /// a frame with none.
    pub frames: Vec<FrameEval>,
    /// Prediction stamps without ground truth: not scored, as the release
    /// scores the annotated images only.
    pub unpaired_predictions: usize,
    /// Damage met while reading (damaged chunks, a file cut short); the messages
    /// around it are scored.
    pub damage: Vec<Damage>,
}

/// Why a bag cannot be scored.
#[derive(Debug, thiserror::Error)]
pub enum BagEvalError {
    /// The bag could not be opened, or a message on a scored topic did not decode.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// The bag is damaged and a scored topic has no message left.
    #[error("the bag is damaged: {0}")]
    Damaged(Damage),
    /// A scored topic has no message.
    #[error("no messages on {topic} (topics in the bag: {available})")]
    MissingTopic {
        /// The topic asked for.
        topic: String,
        /// The topics the bag has.
        available: String,
    },
    /// A detection cannot be scored.
    #[error("frame {frame}: {what}: {source}")]
    Frame {
        /// The frame's stamp, `sec.nanosec`.
        frame: String,
        /// "ground truth" or "predictions".
        what: &'static str,
        /// The detection and its problem.
        source: DetectionError,
    },
}

/// The frame id of a header stamp: `sec.nanosec`, nanoseconds in nine digits.
pub fn stamp_id(t: &Time) -> String {
    format!("{}.{:09}", t.sec, t.nanosec)
}

/// Reads the `predictions` and `ground_truth` topics of a bag into frames.
pub fn frames_from_bag(
    path: &Path,
    predictions: &str,
    ground_truth: &str,
) -> Result<BagFrames, BagEvalError> {
    let mut gt: BTreeMap<Time, Detection3DArray> = BTreeMap::new();
    let mut pred: BTreeMap<Time, Detection3DArray> = BTreeMap::new();
    let mut topics = BTreeSet::new();
    let mut damage = Vec::new();
    for message in BagInput::open(path)?.messages() {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                damage.push(e);
                continue;
            }
        };
        if !topics.contains(message.topic()) {
            topics.insert(message.topic().to_string());
        }
        let target = match message.topic() {
            t if t == ground_truth => &mut gt,
            t if t == predictions => &mut pred,
            _ => continue,
        };
        let array: Detection3DArray = message.decode()?;
        // Two arrays with one stamp on one topic hold one frame's detections.
        target
            .entry(array.header.stamp)
            .or_default()
            .detections
            .extend(array.detections);
    }
    let available = || topics.iter().cloned().collect::<Vec<_>>().join(", ");
    for topic in [ground_truth, predictions] {
        if !topics.contains(topic) {
            // A bag cut short before the topic began is reported as the damage it is.
            return Err(match damage.into_iter().next() {
                Some(e) => BagEvalError::Damaged(e),
                None => BagEvalError::MissingTopic {
                    topic: topic.to_string(),
                    available: available(),
                },
            });
        }
    }
    let mut frames = Vec::with_capacity(gt.len());
    for (stamp, truth) in &gt {
        let guess = pred.remove(stamp).unwrap_or_default();
        let frame =
            frame_from_arrays(stamp_id(stamp), truth, &guess).map_err(|(what, source)| {
                BagEvalError::Frame {
                    frame: stamp_id(stamp),
                    what,
                    source,
                }
            })?;
        frames.push(frame);
    }
    Ok(BagFrames {
        frames,
        unpaired_predictions: pred.len(),
        damage,
    })
}
