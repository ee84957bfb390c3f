//! Ground truth and predictions from `vision_msgs/Detection3DArray`s, read with the bag
//! layout's own parsers ([`crate::frame::parse_detection`],
//! [`crate::frame::parse_ground_truth`]) so that `georef eval` and `georef replay` agree.
//!
//! A ground-truth mug without a `handle_visible` hypothesis counts as having its handle
//! visible, the release's default.

use super::{check_size, FrameEval, GroundTruth, Prediction};
use crate::frame::{parse_detection, parse_ground_truth};
use crate::geometry::{Category, PoseEstimate};
use crate::msgs::vision_msgs::Detection3DArray;

/// Why a detection cannot be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("detection {id:?}: {reason}")]
pub struct DetectionError {
    /// Its `id`.
    pub id: String,
    /// What is wrong.
    pub reason: String,
}

/// The category of a class name and a checked size (positive for ground truth).
fn checked(
    id: &str,
    class: &str,
    estimate: &PoseEstimate,
    strict_size: bool,
) -> Result<Category, DetectionError> {
    let fail = |reason: String| DetectionError {
        id: id.to_string(),
        reason,
    };
    let category: Category = class.parse().map_err(|e| fail(format!("{e}")))?;
    check_size(&estimate.size, strict_size).map_err(|e| fail(e.to_string()))?;
    Ok(category)
}

/// The ground-truth objects of an array; the first unusable entry is an error.
pub fn ground_truth_from_array(msg: &Detection3DArray) -> Result<Vec<GroundTruth>, DetectionError> {
    let (objects, failures) = parse_ground_truth(msg);
    if let Some(f) = failures.into_iter().next() {
        return Err(DetectionError {
            id: f.id,
            reason: f.reason,
        });
    }
    objects
        .into_iter()
        .map(|o| {
            let category = checked(&o.id, &o.class, &o.estimate, true)?;
            Ok(GroundTruth {
                category,
                pose: o.estimate,
                handle_visible: o.handle_visible.unwrap_or(true),
            })
        })
        .collect()
}

/// The predictions of an array; the first unusable entry is an error.
pub fn predictions_from_array(msg: &Detection3DArray) -> Result<Vec<Prediction>, DetectionError> {
    msg.detections
        .iter()
        .map(|d| {
            let p = parse_detection(d).map_err(|f| DetectionError {
                id: f.id,
                reason: f.reason,
            })?;
            let category = checked(&p.id, &p.class, &p.estimate, false)?;
            Ok(Prediction {
                category,
                pose: p.estimate,
                score: p.score,
            })
        })
        .collect()
}

/// One frame from its ground-truth and prediction arrays; an error says which of the
/// two ("ground truth" or "predictions") holds the bad detection.
pub fn frame_from_arrays(
    id: String,
    gt: &Detection3DArray,
    pred: &Detection3DArray,
) -> Result<FrameEval, (&'static str, DetectionError)> {
    let gt = ground_truth_from_array(gt).map_err(|e| ("ground truth", e))?;
    let pred = predictions_from_array(pred).map_err(|e| ("predictions", e))?;
    Ok(FrameEval { id, gt, pred })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{
        detection_message, ground_truth_message, GroundTruthObject, HANDLE_VISIBLE,
    };
    use crate::msgs::std_msgs::Header;
    use nalgebra::{Rotation3, Vector3};

    fn estimate() -> PoseEstimate {
        let rotation = *Rotation3::from_euler_angles(0.1, -0.7, 0.3).matrix();
        PoseEstimate {
            rotation,
            translation: Vector3::new(0.1, -0.05, 0.8),
            size: Vector3::new(0.12, 0.1, 0.09),
        }
    }

    fn gt_array(class: &str, handle_visible: Option<bool>) -> Detection3DArray {
        let object = GroundTruthObject {
            id: "g0".into(),
            class: class.into(),
            estimate: estimate(),
            handle_visible,
        };
        Detection3DArray {
            header: Header::default(),
            detections: vec![ground_truth_message(&Header::default(), &object)],
        }
    }

    #[test]
    fn handle_visibility_is_read_from_the_ground_truth() {
        for (flag, visible) in [(Some(true), true), (Some(false), false), (None, true)] {
            let msg = gt_array("mug", flag);
            assert_eq!(
                msg.detections[0].results.len(),
                if flag.is_some() { 2 } else { 1 }
            );
            if flag.is_some() {
                assert_eq!(
                    msg.detections[0].results[1].hypothesis.class_id,
                    HANDLE_VISIBLE
                );
            }
            let gt = ground_truth_from_array(&msg).unwrap();
            assert_eq!(
                (gt[0].category, gt[0].handle_visible),
                (Category::Mug, visible)
            );
            assert!((gt[0].pose.rotation - estimate().rotation).abs().max() < 1e-12);
            assert_eq!(gt[0].pose.translation, estimate().translation);
        }
    }

    #[test]
    fn unusable_detections_name_themselves() {
        let e = ground_truth_from_array(&gt_array("teapot", None)).unwrap_err();
        assert_eq!(e.id, "g0");
        assert!(e.to_string().contains("teapot"), "{e}");

        let mut msg = gt_array("mug", Some(true));
        msg.detections[0].results.clear();
        assert!(ground_truth_from_array(&msg)
            .unwrap_err()
            .reason
            .contains("no results"));

        let mut msg = gt_array("mug", None);
        msg.detections[0].bbox.size.y = 0.0;
        assert!(ground_truth_from_array(&msg)
            .unwrap_err()
            .reason
            .contains("positive"));
        // A zero-size prediction is scorable (it overlaps nothing); a negative one is not.
        let mut d = detection_message(&Header::default(), "p0", "bowl", &estimate(), 0.5);
        d.bbox.size.y = 0.0;
        let mut msg = Detection3DArray {
            header: Header::default(),
            detections: vec![d],
        };
        assert_eq!(predictions_from_array(&msg).unwrap()[0].score, 0.5);
        msg.detections[0].bbox.size.x = -0.1;
        assert!(predictions_from_array(&msg)
            .unwrap_err()
            .reason
            .contains("non-negative"));

        let mut msg = gt_array("can", None);
        msg.detections[0].results[0].pose.pose.orientation.w = f64::NAN;
        assert!(ground_truth_from_array(&msg)
            .unwrap_err()
            .reason
            .contains("not a usable pose"));
    }
}
