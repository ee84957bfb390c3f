//! The Detection3D layout: reading a detection's id, class, score, pose and size, and
//! building detections and ground-truth entries in the same convention.

use super::{Failure, HANDLE_VISIBLE};
use crate::geometry::PoseEstimate;
use crate::msgs::geometry_msgs::{Pose, PoseWithCovariance};
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::{
    BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose,
};
use crate::status::StatusCode;

/// The fields georef reads from a Detection3D.
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedDetection {
    /// `id`.
    pub id: String,
    /// `results[0].hypothesis.class_id`.
    pub class: String,
    /// `results[0].hypothesis.score`.
    pub score: f64,
    /// `results[0].pose.pose` with size `bbox.size`.
    pub estimate: PoseEstimate,
}

/// Reads a detection's id, class, score, pose and size. Only what cannot be
/// represented fails here (no hypothesis, a pose that names no rotation); the class
/// and size are judged by the refiner.
pub fn parse_detection(d: &Detection3D) -> Result<ParsedDetection, Failure> {
    let Some(first) = d.results.first() else {
        return Err(Failure {
            id: d.id.clone(),
            class: String::new(),
            code: StatusCode::UnknownClass,
            reason: "Detection3D has no results: no class, score or initial pose".into(),
        });
    };
    let class = first.hypothesis.class_id.clone();
    let Some((rotation, translation)) = first.pose.pose.to_rotation_translation() else {
        return Err(Failure {
            id: d.id.clone(),
            class,
            code: StatusCode::BadPose,
            reason: format!(
                "results[0].pose.pose is not a usable pose (orientation {:?}, position {:?})",
                first.pose.pose.orientation, first.pose.pose.position
            ),
        });
    };
    Ok(ParsedDetection {
        id: d.id.clone(),
        class,
        score: first.hypothesis.score,
        estimate: PoseEstimate {
            rotation,
            translation,
            size: d.bbox.size.into(),
        },
    })
}

/// Builds a Detection3D in the layout's convention (pose in `results[0]` and in the box
/// centre, size in the box) — for detectors, the REAL275 converter and our outputs.
pub fn detection_message(
    header: &Header,
    id: &str,
    class: &str,
    estimate: &PoseEstimate,
    score: f64,
) -> Detection3D {
    let pose = Pose::from_rotation_translation(&estimate.rotation, &estimate.translation);
    Detection3D {
        header: header.clone(),
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis {
                class_id: class.to_string(),
                score,
            },
            pose: PoseWithCovariance {
                pose,
                covariance: [0.0; 36],
            },
        }],
        bbox: BoundingBox3D {
            center: pose,
            size: estimate.size.into(),
        },
        id: id.to_string(),
    }
}

/// One ground-truth object.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruthObject {
    /// Its id (free-form; the converter uses `scene_N/XXXX/gt_k`).
    pub id: String,
    /// The category name.
    pub class: String,
    /// The true pose and size.
    pub estimate: PoseEstimate,
    /// For mugs: whether the handle is visible (decides the symmetry in the metrics);
    /// `None` when the message does not say.
    pub handle_visible: Option<bool>,
}

/// Builds a `/georef/ground_truth` entry: score 1, and the handle hypothesis when given.
pub fn ground_truth_message(header: &Header, object: &GroundTruthObject) -> Detection3D {
    let mut d = detection_message(header, &object.id, &object.class, &object.estimate, 1.0);
    if let Some(visible) = object.handle_visible {
        let mut second = d.results[0].clone();
        second.hypothesis = ObjectHypothesis {
            class_id: HANDLE_VISIBLE.into(),
            score: if visible { 1.0 } else { 0.0 },
        };
        d.results.push(second);
    }
    d
}

/// Reads a ground-truth array; entries that cannot be read come back as failures.
pub fn parse_ground_truth(msg: &Detection3DArray) -> (Vec<GroundTruthObject>, Vec<Failure>) {
    let mut objects = Vec::new();
    let mut failures = Vec::new();
    for d in &msg.detections {
        match parse_detection(d) {
            Ok(p) => {
                let handle_visible = d
                    .results
                    .iter()
                    .skip(1)
                    .find(|r| r.hypothesis.class_id == HANDLE_VISIBLE)
                    .map(|r| r.hypothesis.score >= 0.5);
                objects.push(GroundTruthObject {
                    id: p.id,
                    class: p.class,
                    estimate: p.estimate,
                    handle_visible,
                });
            }
            Err(f) => failures.push(f),
        }
    }
    (objects, failures)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::test_util::{est, hdr};

    #[test]
    fn ground_truth_round_trips_with_handle() {
        let objs = [
            GroundTruthObject {
                id: "g0".into(),
                class: "mug".into(),
                estimate: est(),
                handle_visible: Some(false),
            },
            GroundTruthObject {
                id: "g1".into(),
                class: "bowl".into(),
                estimate: est(),
                handle_visible: None,
            },
        ];
        let msg = Detection3DArray {
            header: hdr(1),
            detections: objs
                .iter()
                .map(|o| ground_truth_message(&hdr(1), o))
                .collect(),
        };
        assert_eq!(
            msg.detections[0].results[1].hypothesis.class_id,
            HANDLE_VISIBLE
        );
        assert_eq!(msg.detections[0].results[0].hypothesis.score, 1.0);
        let (back, failures) = parse_ground_truth(&msg);
        assert!(failures.is_empty());
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].handle_visible, Some(false));
        assert_eq!(back[1].handle_visible, None);
        assert!((back[0].estimate.translation - est().translation).norm() < 1e-12);
    }
}
