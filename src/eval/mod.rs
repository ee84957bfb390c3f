//! The NOCS benchmark metrics, as the CATRE/GeoReF release computes them
//! (`compute_independent_mAP` with the CATRE IoU fix).
//!
//! For each category separately, over all frames:
//! - **3D IoU 25/50/75.** Per frame, predictions are taken in descending score order;
//!   each takes, among the still free ground truths of its class, the one of highest
//!   IoU ([`box_iou`]) if that IoU is strictly above the threshold. Every threshold is
//!   matched on its own.
//! - **Pose (5°2cm, 5°5cm, 10°2cm, 10°5cm, 10°10cm, 5°, 10°, 2cm, 5cm).** Only the
//!   predictions and ground truths matched at IoU 10 % take part: the others are
//!   neither false positives nor misses here, so the recall denominator is the number
//!   of ground truths matched at IoU 10 %. Each such prediction, in score order, takes
//!   the first free ground truth, in ascending order of (degrees + centimetres), whose
//!   errors are within both thresholds (inclusive). "5°" and "10°" bound the
//!   translation by 100 cm; "2cm" and "5cm" bound the rotation by 360°, as the release.
//!   Errors: [`rotation_error_deg`] (y-axis angle for the symmetric cases),
//!   [`translation_error_cm`].
//! - **AP** ([`average_precision`]) of the class's predictions pooled over frames, in
//!   percent; the mean is over all six categories, so a category without any ground
//!   truth counts as 0 (the release does the same; with predictions of such a category
//!   the release yields NaN, here 0).
//!
//! Symmetric cases: bottle, bowl, can, and a mug whose ground truth says its handle is
//! not visible. Predictions with a negative (or NaN) score are ignored, as the release
//! drops detections scoring below its threshold of 0 before refining them.
//! Among equal scores or equal IoUs the later item goes first (the release's reversed
//! `argsort`); among equal pose errors the earlier ground truth.

mod ap;
pub mod bag;
pub mod confidence;
pub mod detections;
mod geometry;
mod input;
mod metrics;
pub mod sequence;

use rayon::prelude::*;

use crate::geometry::{Category, PoseEstimate};

pub use ap::{average_precision, Ranked};
pub use geometry::{box_iou, rotation_error_deg, translation_error_cm, SYMMETRY_STEPS};
pub use input::{
    check_rotation, check_size, frames_from_json, pose_from_matrix4, InputError, PoseError,
    ROTATION_TOLERANCE,
};
pub use metrics::{table_rows, ClassCounts, MetricSet, Metrics, METRIC_NAMES};

/// A ground-truth object of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruth {
    /// Its category.
    pub category: Category,
    /// Its pose and size (metres, no scale in the rotation).
    pub pose: PoseEstimate,
    /// Whether a mug's handle is visible in this view; a mug without a visible handle
    /// is scored as symmetric about y. Ignored for the other categories.
    pub handle_visible: bool,
}

/// A predicted object of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Its category.
    pub category: Category,
    /// Its pose and size.
    pub pose: PoseEstimate,
    /// The detector's confidence; it ranks predictions for AP. Negative: ignored.
    pub score: f64,
}

/// One frame's ground truths and predictions.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEval {
    /// The frame's name (image id, header stamp), used in messages.
    pub id: String,
    /// Its annotated objects.
    pub gt: Vec<GroundTruth>,
    /// Its predictions.
    pub pred: Vec<Prediction>,
}

/// IoU thresholds matched; the first gates the pose metrics and is not reported.
const IOU_THRESHOLDS: [f64; 4] = [0.10, 0.25, 0.50, 0.75];

/// (degrees, centimetres) of the pose metrics, in [`MetricSet`] order.
const POSE_THRESHOLDS: [(f64, f64); 9] = [
    (5.0, 2.0),
    (5.0, 5.0),
    (10.0, 2.0),
    (10.0, 5.0),
    (10.0, 10.0),
    (5.0, 100.0),
    (10.0, 100.0),
    (360.0, 2.0),
    (360.0, 5.0),
];

/// Whether a (prediction, ground truth) pair of one class is scored as y-symmetric.
fn y_symmetric(gt: &GroundTruth) -> bool {
    gt.category.is_y_symmetric() || (gt.category == Category::Mug && !gt.handle_visible)
}

/// One category's ranked outcomes, gathered over frames.
#[derive(Debug, Default)]
struct Tally {
    /// Per reported IoU threshold (25, 50, 75).
    iou: [Vec<Ranked>; 3],
    /// Per pose threshold pair.
    pose: [Vec<Ranked>; 9],
    /// Ground truths of the category.
    gt: usize,
    /// Ground truths matched at IoU 10 %: the pose metrics' recall denominator.
    gt_pose: usize,
}

impl Tally {
    fn append(&mut self, other: Tally) {
        for (a, b) in self.iou.iter_mut().zip(other.iou) {
            a.extend(b);
        }
        for (a, b) in self.pose.iter_mut().zip(other.pose) {
            a.extend(b);
        }
        self.gt += other.gt;
        self.gt_pose += other.gt_pose;
    }
}

/// Greedy IoU matching at one threshold; `order[i]` lists ground truths by descending
/// IoU for prediction i. Returns each prediction's ground truth and which are taken.
fn match_iou(
    iou: &[Vec<f32>],
    order: &[Vec<usize>],
    num_gt: usize,
    threshold: f64,
) -> (Vec<Option<usize>>, Vec<bool>) {
    let mut taken = vec![false; num_gt];
    let mut pred_match = vec![None; iou.len()];
    for (i, gts) in order.iter().enumerate() {
        for &j in gts {
            if taken[j] {
                continue;
            }
            let v = f64::from(iou[i][j]);
            if v < threshold {
                break;
            }
            // Equal to the threshold: the release neither matches nor stops.
            if v > threshold {
                taken[j] = true;
                pred_match[i] = Some(j);
                break;
            }
        }
    }
    (pred_match, taken)
}

/// Matches one category of one frame and ranks its predictions.
fn tally_class(gts: &[&GroundTruth], preds: &[&Prediction]) -> Tally {
    let mut tally = Tally {
        gt: gts.len(),
        ..Tally::default()
    };
    let scores: Vec<f64> = preds.iter().map(|p| p.score).collect();
    let mut by_score: Vec<usize> = (0..preds.len()).collect();
    by_score.sort_by(|&a, &b| ap::by_score_desc(&scores, a, b));
    let preds: Vec<&Prediction> = by_score.iter().map(|&i| preds[i]).collect();

    // The release stores IoUs as float32; keeping that rounding keeps its ties.
    let iou: Vec<Vec<f32>> = preds
        .iter()
        .map(|p| {
            gts.iter()
                .map(|g| box_iou(&p.pose, &g.pose, y_symmetric(g)) as f32)
                .collect()
        })
        .collect();
    let order: Vec<Vec<usize>> = iou
        .iter()
        .map(|row| {
            let mut o: Vec<usize> = (0..gts.len()).collect();
            o.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(b.cmp(&a)));
            o
        })
        .collect();

    let (gate_pred, gate_gt) = match_iou(&iou, &order, gts.len(), IOU_THRESHOLDS[0]);
    for (k, &threshold) in IOU_THRESHOLDS[1..].iter().enumerate() {
        let (pred_match, _) = match_iou(&iou, &order, gts.len(), threshold);
        tally.iou[k] = preds
            .iter()
            .zip(&pred_match)
            .map(|(p, m)| Ranked {
                score: p.score,
                matched: m.is_some(),
            })
            .collect();
    }

    let kept_preds: Vec<&Prediction> = preds
        .iter()
        .zip(&gate_pred)
        .filter(|(_, m)| m.is_some())
        .map(|(p, _)| *p)
        .collect();
    let kept_gts: Vec<&GroundTruth> = gts
        .iter()
        .zip(&gate_gt)
        .filter(|(_, &t)| t)
        .map(|(g, _)| *g)
        .collect();
    tally.gt_pose = kept_gts.len();
    let errors: Vec<Vec<(f64, f64)>> = kept_preds
        .iter()
        .map(|p| {
            kept_gts
                .iter()
                .map(|g| {
                    (
                        rotation_error_deg(&p.pose.rotation, &g.pose.rotation, y_symmetric(g)),
                        translation_error_cm(&p.pose.translation, &g.pose.translation),
                    )
                })
                .collect()
        })
        .collect();
    let pose_order: Vec<Vec<usize>> = errors
        .iter()
        .map(|row| {
            let mut o: Vec<usize> = (0..kept_gts.len()).collect();
            o.sort_by(|&a, &b| (row[a].0 + row[a].1).total_cmp(&(row[b].0 + row[b].1)));
            o
        })
        .collect();
    for (k, &(max_deg, max_cm)) in POSE_THRESHOLDS.iter().enumerate() {
        let mut taken = vec![false; kept_gts.len()];
        tally.pose[k] = kept_preds
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let hit = pose_order[i].iter().copied().find(|&j| {
                    let (deg, cm) = errors[i][j];
                    !taken[j] && deg <= max_deg && cm <= max_cm
                });
                if let Some(j) = hit {
                    taken[j] = true;
                }
                Ranked {
                    score: p.score,
                    matched: hit.is_some(),
                }
            })
            .collect();
    }
    tally
}

/// Whether a prediction takes part: a negative or NaN score excludes it.
fn scored(p: &Prediction) -> bool {
    p.score >= 0.0
}

/// One frame's tallies, per category in class-id order, plus its ignored predictions.
fn tally_frame(frame: &FrameEval) -> ([Tally; 6], usize) {
    let ignored = frame.pred.iter().filter(|p| !scored(p)).count();
    let tallies = Category::ALL.map(|c| {
        let gts: Vec<&GroundTruth> = frame.gt.iter().filter(|g| g.category == c).collect();
        let preds: Vec<&Prediction> = frame
            .pred
            .iter()
            .filter(|p| p.category == c && scored(p))
            .collect();
        tally_class(&gts, &preds)
    });
    (tallies, ignored)
}

/// Scores predictions against ground truth with the NOCS metrics (see the module doc).
///
/// Frames are matched independently (in parallel); the result does not depend on the
/// thread count.
pub fn evaluate(frames: &[FrameEval]) -> Metrics {
    let per_frame: Vec<([Tally; 6], usize)> = frames.par_iter().map(tally_frame).collect();
    let mut totals: [Tally; 6] = Default::default();
    let mut ignored = 0;
    for (tallies, n) in per_frame {
        ignored += n;
        for (total, t) in totals.iter_mut().zip(tallies) {
            total.append(t);
        }
    }
    let mut per_class = std::collections::BTreeMap::new();
    let mut counts = std::collections::BTreeMap::new();
    for (c, t) in Category::ALL.into_iter().zip(&totals) {
        let mut values = [0.0; 12];
        let (iou, pose) = values.split_at_mut(3);
        for (v, ranked) in iou.iter_mut().zip(&t.iou) {
            *v = 100.0 * average_precision(ranked, t.gt);
        }
        for (v, ranked) in pose.iter_mut().zip(&t.pose) {
            *v = 100.0 * average_precision(ranked, t.gt_pose);
        }
        per_class.insert(c, MetricSet::from_values(values));
        counts.insert(
            c,
            ClassCounts {
                ground_truths: t.gt,
                predictions: t.iou[0].len(),
            },
        );
    }
    Metrics::new(per_class, counts, ignored)
}
