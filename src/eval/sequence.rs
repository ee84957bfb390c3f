//! Metrics over time on a replayed camera sequence (`georef synth --sequence`, then
//! `georef replay`): how the estimates hold up between detections.
//!
//! A frame's *frames since detection* counts the frames (stamps on the detections
//! topic, which carries an array every frame, empty when the detector did not run)
//! since the last one whose array was not empty. Every annotated frame is scored three
//! ways:
//! - **held**: each id's last detection (its initial estimate), held unchanged;
//! - **detection frames**: each id's refined pose from its last detection frame, held;
//! - **as published**: the frame's own `/georef/refined` (tracked ids included when the
//!   replay tracked).
//!
//! The two held variants only predict ids the frame's ground truth has (the objects
//! in view), which needs ground-truth ids equal to detection ids, as `georef synth`
//! writes them. Means are over the categories with ground truth ([`present_mean`]):
//! a short sequence need not show all six.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::Path;

use super::bag::{stamp_id, BagEvalError};
use super::detections::{ground_truth_from_array, predictions_from_array};
use super::{evaluate, FrameEval, MetricSet, Metrics, Prediction};
use crate::bag::BagReader;
use crate::frame::{TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_REFINED, TOPIC_STATUS};
use crate::geometry::Category;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::{RefinementStatus, SOURCE_TRACK};
use crate::msgs::vision_msgs::Detection3DArray;

/// The frames-since-detection buckets reported: (label, first, last).
pub const BUCKETS: [(&str, u32, u32); 4] = [("0", 0, 0), ("1-5", 1, 5), ("6-15", 6, 15), (">15", 16, u32::MAX)];

/// One annotated frame, scored three ways.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedFrame {
    /// Frames since the last frame with detections.
    pub since: u32,
    /// Each id's last detection, held.
    pub held: FrameEval,
    /// Each id's refined pose of its last detection frame, held.
    pub detection_frames: FrameEval,
    /// The frame's published refined detections.
    pub published: FrameEval,
}

/// Which of a [`TimedFrame`]'s scorings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// [`TimedFrame::held`].
    Held,
    /// [`TimedFrame::detection_frames`].
    DetectionFrames,
    /// [`TimedFrame::published`].
    Published,
}

impl Variant {
    /// All three, in table order.
    pub const ALL: [Variant; 3] = [Variant::Held, Variant::DetectionFrames, Variant::Published];

    /// A row label.
    pub fn label(self) -> &'static str {
        match self {
            Variant::Held => "last detection held",
            Variant::DetectionFrames => "refined on detection frames only",
            Variant::Published => "as published",
        }
    }

    fn of(self, f: &TimedFrame) -> &FrameEval {
        match self {
            Variant::Held => &f.held,
            Variant::DetectionFrames => &f.detection_frames,
            Variant::Published => &f.published,
        }
    }
}

/// A replayed sequence bag, frame by frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// Annotated frames after the first detection, in stamp order.
    pub frames: Vec<TimedFrame>,
    /// Statuses of ids refined from a track: 0 means the replay did not track.
    pub tracked_statuses: usize,
}

#[derive(Default)]
struct Stamp {
    gt: Option<Detection3DArray>,
    detections: Option<Detection3DArray>,
    refined: Option<Detection3DArray>,
    /// Ids refined from their detection in this frame.
    detected_ok: HashSet<String>,
}

/// Reads a replayed bag's detections, ground truth, refined detections and statuses.
pub fn sequence_from_bag(path: &Path) -> Result<Sequence, BagEvalError> {
    let mut stamps: BTreeMap<Time, Stamp> = BTreeMap::new();
    let mut tracked_statuses = 0;
    let mut seen = HashSet::new();
    for message in BagReader::open(path)? {
        // A damaged tail is left out; what came before it is scored.
        let Ok(message) = message else { break };
        seen.insert(message.topic().to_string());
        match message.topic() {
            TOPIC_STATUS => {
                let s: RefinementStatus = message.decode()?;
                if s.init_source == SOURCE_TRACK {
                    tracked_statuses += 1;
                } else if s.code == 0 {
                    stamps.entry(s.header.stamp).or_default().detected_ok.insert(s.id);
                }
            }
            t @ (TOPIC_DETECTIONS | TOPIC_GROUND_TRUTH | TOPIC_REFINED) => {
                let a: Detection3DArray = message.decode()?;
                let e = stamps.entry(a.header.stamp).or_default();
                let slot = match t {
                    TOPIC_DETECTIONS => &mut e.detections,
                    TOPIC_GROUND_TRUTH => &mut e.gt,
                    _ => &mut e.refined,
                };
                slot.get_or_insert_with(|| Detection3DArray { header: a.header.clone(), detections: vec![] })
                    .detections
                    .extend(a.detections);
            }
            _ => {}
        }
    }
    for topic in [TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_REFINED] {
        if !seen.contains(topic) {
            return Err(BagEvalError::MissingTopic {
                topic: topic.to_string(),
                available: seen.iter().cloned().collect::<Vec<_>>().join(", "),
            });
        }
    }
    let mut frames = Vec::new();
    let mut since: Option<u32> = None;
    let mut held: HashMap<String, Prediction> = HashMap::new();
    let mut refined_held: HashMap<String, Prediction> = HashMap::new();
    let frame_error = |stamp: &Time, what, e: super::detections::DetectionError| BagEvalError::Frame {
        frame: stamp_id(stamp),
        what,
        source: e,
    };
    for (stamp, s) in &stamps {
        if let Some(d) = &s.detections {
            if d.detections.is_empty() {
                since = since.map(|n| n.saturating_add(1));
            } else {
                since = Some(0);
                let preds = predictions_from_array(d).map_err(|e| frame_error(stamp, "predictions", e))?;
                for (det, p) in d.detections.iter().zip(preds) {
                    held.insert(det.id.clone(), p);
                }
            }
        }
        let refined = match &s.refined {
            Some(r) => {
                let preds = predictions_from_array(r).map_err(|e| frame_error(stamp, "predictions", e))?;
                r.detections.iter().map(|d| d.id.clone()).zip(preds).collect::<Vec<_>>()
            }
            None => Vec::new(),
        };
        for (id, p) in &refined {
            if s.detected_ok.contains(id) {
                refined_held.insert(id.clone(), *p);
            }
        }
        let (Some(n), Some(gt)) = (since, &s.gt) else { continue };
        let truth = ground_truth_from_array(gt).map_err(|e| frame_error(stamp, "ground truth", e))?;
        let in_view: Vec<&String> = gt.detections.iter().map(|d| &d.id).collect();
        let pick = |m: &HashMap<String, Prediction>| in_view.iter().filter_map(|id| m.get(*id).copied()).collect();
        let frame = |pred| FrameEval { id: stamp_id(stamp), gt: truth.clone(), pred };
        frames.push(TimedFrame {
            since: n,
            held: frame(pick(&held)),
            detection_frames: frame(pick(&refined_held)),
            published: frame(refined.into_iter().map(|(_, p)| p).collect()),
        });
    }
    Ok(Sequence { frames, tracked_statuses })
}

/// The mean over the categories that have ground truth (0 when none has).
pub fn present_mean(m: &Metrics) -> MetricSet {
    let present: Vec<MetricSet> = Category::ALL
        .iter()
        .filter(|c| m.counts.get(c).is_some_and(|n| n.ground_truths > 0))
        .map(|c| m.per_class.get(c).copied().unwrap_or_default())
        .collect();
    let mut sum = [0.0; 12];
    for set in &present {
        for (s, v) in sum.iter_mut().zip(set.values()) {
            *s += v;
        }
    }
    MetricSet::from_values(sum.map(|s| s / present.len().max(1) as f64))
}

impl Sequence {
    /// The metrics of one scoring over the frames whose frames-since-detection is in
    /// `first..=last`, with the number of frames; `None` when there is none.
    pub fn metrics(&self, variant: Variant, first: u32, last: u32) -> Option<(Metrics, usize)> {
        let frames: Vec<FrameEval> =
            self.frames.iter().filter(|f| (first..=last).contains(&f.since)).map(|f| variant.of(f).clone()).collect();
        (!frames.is_empty()).then(|| (evaluate(&frames), frames.len()))
    }

    /// The largest frames-since-detection of any frame.
    pub fn max_since(&self) -> u32 {
        self.frames.iter().map(|f| f.since).max().unwrap_or(0)
    }

    /// Every scoring's non-empty buckets with their frame count, the mean over the
    /// categories present and the per-category metrics (%):
    /// `{"as published": {"6-15": {"frames": n, "mean": {...}, "per_class": {...}}}}`.
    pub fn buckets_json(&self) -> serde_json::Result<serde_json::Value> {
        let mut out = serde_json::Map::new();
        for v in Variant::ALL {
            let mut buckets = serde_json::Map::new();
            for (label, first, last) in BUCKETS {
                let Some((m, n)) = self.metrics(v, first, last) else { continue };
                let mut entry = serde_json::Map::new();
                entry.insert("frames".into(), n.into());
                entry.insert("mean".into(), serde_json::to_value(present_mean(&m))?);
                entry.insert("per_class".into(), serde_json::to_value(&m)?["per_class"].take());
                buckets.insert(label.into(), entry.into());
            }
            out.insert(v.label().into(), buckets.into());
        }
        Ok(out.into())
    }

    /// A text table: for each scoring, a row per non-empty bucket (mean over the
    /// categories present, %).
    pub fn bucket_table(&self, variants: &[Variant]) -> String {
        use std::fmt::Write;
        let mut s = format!("{:<40} {:>7}", "frames since detection", "#frames");
        for name in ["IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "2cm", "5cm"] {
            let _ = write!(s, " {name:>7}");
        }
        s.push('\n');
        for v in variants {
            for (label, first, last) in BUCKETS {
                let Some((m, n)) = self.metrics(*v, first, last) else { continue };
                let x = present_mean(&m);
                let _ = writeln!(
                    s,
                    "{:<40} {n:>7} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1} {:>7.1}",
                    format!("{} {label}", v.label()),
                    x.iou50,
                    x.iou75,
                    x.deg5_cm2,
                    x.deg5_cm5,
                    x.deg10_cm2,
                    x.cm2,
                    x.cm5
                );
            }
        }
        s
    }
}
