//! Ground truth and predictions as `vision_msgs/Detection3DArray`, the way bags carry
//! them (`/georef/ground_truth`, `/georef/detections`, `/georef/refined`).
//!
//! Every detection: pose in `results[0].pose.pose`, size in `bbox.size`, category name
//! in `results[0].hypothesis.class_id`, score in `results[0].hypothesis.score`, id in
//! `id`. A ground-truth mug also has a hypothesis with class id `handle_visible` (in
//! `results[1]` when written here) whose score is 1 when the handle is visible and 0
//! when not; without it the handle counts as visible (the release's default).

use nalgebra::Vector3;

use super::{pose_from_quaternion, FrameEval, GroundTruth, Prediction};
use crate::geometry::Category;
use crate::msgs::geometry_msgs::{Pose, PoseWithCovariance, Vector3 as RosVector3};
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::{
    BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose,
};

/// The class id of the hypothesis that carries a ground-truth mug's handle visibility.
pub const HANDLE_VISIBLE: &str = "handle_visible";

/// Why a detection cannot be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("detection {index} (id {id:?}): {reason}")]
pub struct DetectionError {
    /// Its position in the array.
    pub index: usize,
    /// Its `id`.
    pub id: String,
    /// What is wrong.
    pub reason: String,
}

/// The category, pose and score of a detection's first hypothesis.
fn first_hypothesis(
    d: &Detection3D,
    index: usize,
    strict_size: bool,
) -> Result<(Category, super::PoseEstimate, f64), DetectionError> {
    let fail = |reason: String| DetectionError {
        index,
        id: d.id.clone(),
        reason,
    };
    let first = d
        .results
        .first()
        .ok_or_else(|| fail("no results: class, score and pose are in results[0]".into()))?;
    let category: Category = first
        .hypothesis
        .class_id
        .parse()
        .map_err(|e| fail(format!("{e}")))?;
    let size = Vector3::new(d.bbox.size.x, d.bbox.size.y, d.bbox.size.z);
    super::check_size(&size, strict_size).map_err(|e| fail(e.to_string()))?;
    let p = &first.pose.pose;
    let o = &p.orientation;
    let pose = pose_from_quaternion(
        [p.position.x, p.position.y, p.position.z],
        [o.x, o.y, o.z, o.w],
        size,
    )
    .map_err(|e| fail(e.to_string()))?;
    Ok((category, pose, first.hypothesis.score))
}

/// A ground-truth object from its detection (see the module doc).
pub fn ground_truth_from_detection(
    d: &Detection3D,
    index: usize,
) -> Result<GroundTruth, DetectionError> {
    let (category, pose, _) = first_hypothesis(d, index, true)?;
    let handle = d
        .results
        .iter()
        .skip(1)
        .find(|r| r.hypothesis.class_id == HANDLE_VISIBLE);
    let handle_visible = match handle {
        None => true,
        Some(h) if h.hypothesis.score == 1.0 => true,
        Some(h) if h.hypothesis.score == 0.0 => false,
        Some(h) => {
            return Err(DetectionError {
                index,
                id: d.id.clone(),
                reason: format!(
                    "{HANDLE_VISIBLE} score must be 1 or 0, got {}",
                    h.hypothesis.score
                ),
            })
        }
    };
    Ok(GroundTruth {
        category,
        pose,
        handle_visible,
    })
}

/// A prediction from its detection (see the module doc).
pub fn prediction_from_detection(
    d: &Detection3D,
    index: usize,
) -> Result<Prediction, DetectionError> {
    let (category, pose, score) = first_hypothesis(d, index, false)?;
    Ok(Prediction {
        category,
        pose,
        score,
    })
}

/// One frame from its ground-truth and prediction arrays.
pub fn frame_from_arrays(
    id: String,
    gt: &Detection3DArray,
    pred: &Detection3DArray,
) -> Result<FrameEval, (String, DetectionError)> {
    let gt = gt
        .detections
        .iter()
        .enumerate()
        .map(|(i, d)| ground_truth_from_detection(d, i))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| ("ground truth".to_string(), e))?;
    let pred = pred
        .detections
        .iter()
        .enumerate()
        .map(|(i, d)| prediction_from_detection(d, i))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| ("predictions".to_string(), e))?;
    Ok(FrameEval { id, gt, pred })
}

/// The detection that carries a ground-truth object in a bag, with its handle
/// visibility for mugs, so that writers of ground truth and this reader agree.
pub fn ground_truth_detection(gt: &GroundTruth, id: &str, header: &Header) -> Detection3D {
    let pose = Pose::from_rotation_translation(&gt.pose.rotation, &gt.pose.translation);
    let with_pose = |class_id: &str, score: f64| ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis {
            class_id: class_id.to_string(),
            score,
        },
        pose: PoseWithCovariance {
            pose,
            ..PoseWithCovariance::default()
        },
    };
    let mut results = vec![with_pose(gt.category.name(), 1.0)];
    if gt.category == Category::Mug {
        results.push(with_pose(
            HANDLE_VISIBLE,
            if gt.handle_visible { 1.0 } else { 0.0 },
        ));
    }
    let s = gt.pose.size;
    Detection3D {
        header: header.clone(),
        results,
        bbox: BoundingBox3D {
            center: pose,
            size: RosVector3 {
                x: s.x,
                y: s.y,
                z: s.z,
            },
        },
        id: id.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::PoseEstimate;
    use nalgebra::Rotation3;

    fn mug(handle_visible: bool) -> GroundTruth {
        let rotation = *Rotation3::from_euler_angles(0.1, -0.7, 0.3).matrix();
        let pose = PoseEstimate {
            rotation,
            translation: Vector3::new(0.1, -0.05, 0.8),
            size: Vector3::new(0.12, 0.1, 0.09),
        };
        GroundTruth {
            category: Category::Mug,
            pose,
            handle_visible,
        }
    }

    #[test]
    fn ground_truth_round_trips_through_a_detection() {
        for visible in [true, false] {
            let g = mug(visible);
            let d = ground_truth_detection(&g, "7", &Header::default());
            assert_eq!(d.results[1].hypothesis.class_id, HANDLE_VISIBLE);
            let back = ground_truth_from_detection(&d, 0).unwrap();
            assert_eq!(back.handle_visible, visible);
            assert_eq!(back.category, Category::Mug);
            assert!((back.pose.rotation - g.pose.rotation).abs().max() < 1e-12);
            assert_eq!(back.pose.translation, g.pose.translation);
            assert_eq!(back.pose.size, g.pose.size);
        }
    }

    #[test]
    fn bad_detections_name_themselves() {
        let mut d = ground_truth_detection(&mug(true), "m1", &Header::default());
        d.results[0].hypothesis.class_id = "teapot".into();
        let e = ground_truth_from_detection(&d, 3).unwrap_err();
        assert_eq!((e.index, e.id.as_str()), (3, "m1"));
        assert!(e.to_string().contains("teapot"), "{e}");

        let mut d = ground_truth_detection(&mug(true), "m1", &Header::default());
        d.results.clear();
        assert!(prediction_from_detection(&d, 0)
            .unwrap_err()
            .reason
            .contains("no results"));

        let mut d = ground_truth_detection(&mug(true), "m1", &Header::default());
        d.results[1].hypothesis.score = 0.5;
        assert!(ground_truth_from_detection(&d, 0)
            .unwrap_err()
            .reason
            .contains("1 or 0"));

        let mut d = ground_truth_detection(&mug(true), "m1", &Header::default());
        d.results[0].pose.pose.orientation.w = 0.0;
        d.results[0].pose.pose.orientation.x = 0.0;
        d.results[0].pose.pose.orientation.y = 0.0;
        d.results[0].pose.pose.orientation.z = 0.0;
        assert!(prediction_from_detection(&d, 0)
            .unwrap_err()
            .reason
            .contains("unit length"));

        let mut d = ground_truth_detection(&mug(true), "m1", &Header::default());
        d.bbox.size.y = 0.0;
        assert!(ground_truth_from_detection(&d, 0)
            .unwrap_err()
            .reason
            .contains("positive"));
        // A zero-size prediction is scorable (it overlaps nothing).
        assert!(prediction_from_detection(&d, 0).is_ok());
    }
}
