//! A converted [`Frame`] as the replay layout's messages (the conventions of
//! [`crate::frame`] and `docs/bag-layout.md`).

use super::convert::Frame;
use crate::frame::{detection_message, ground_truth_message, GroundTruthObject};
use crate::geometry::Category;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use crate::msgs::pointcloud::encode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::Detection3DArray;

/// The coordinate frame of every message: REAL275 clouds and poses are in the depth
/// camera's optical frame.
pub const FRAME_ID: &str = "camera_color_optical_frame";

/// The four messages of one frame, all with the same header.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameMessages {
    /// `/camera/camera_info`.
    pub camera_info: CameraInfo,
    /// `/georef/object_clouds`.
    pub clouds: ObjectCloudArray,
    /// `/georef/detections`.
    pub detections: Detection3DArray,
    /// `/georef/ground_truth`.
    pub ground_truth: Detection3DArray,
}

/// The id the `index`-th ground-truth instance carries: the id of the detection
/// paired with it (the best-overlapping one when several are), so that a detection's
/// ground truth is found by id; `scene_N/XXXX/gt_<index>` for an instance no detection
/// found.
pub fn ground_truth_id(frame: &Frame, index: usize) -> String {
    frame
        .detections
        .iter()
        .filter(|d| d.ground_truth == Some(index))
        .max_by(|a, b| a.overlap.total_cmp(&b.overlap))
        .map(|d| d.id.clone())
        .unwrap_or_else(|| format!("{}/gt_{index}", frame.key))
}

/// Builds the frame's messages.
pub fn frame_messages(frame: &Frame) -> FrameMessages {
    let (sec, nanosec) = frame.stamp;
    let header = Header {
        stamp: Time { sec, nanosec },
        frame_id: FRAME_ID.to_string(),
    };
    let clouds = ObjectCloudArray {
        header: header.clone(),
        clouds: frame
            .detections
            .iter()
            .map(|d| ObjectCloud {
                id: d.id.clone(),
                cloud: encode_xyz(header.clone(), &d.points),
            })
            .collect(),
    };
    let detections = Detection3DArray {
        header: header.clone(),
        detections: frame
            .detections
            .iter()
            .map(|d| detection_message(&header, &d.id, &class_name(d.class_id), &d.pose, d.score))
            .collect(),
    };
    let ground_truth = Detection3DArray {
        header: header.clone(),
        detections: frame
            .ground_truth
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let object = GroundTruthObject {
                    id: ground_truth_id(frame, i),
                    class: class_name(g.class_id),
                    estimate: g.pose,
                    handle_visible: (g.category() == Some(Category::Mug)).then_some(g.handle_visible),
                };
                ground_truth_message(&header, &object)
            })
            .collect(),
    };
    FrameMessages {
        camera_info: CameraInfo::from_camera(header, &frame.camera),
        clouds,
        detections,
        ground_truth,
    }
}

/// The category name of a NOCS class id, or the number itself for ids outside 1..6
/// (replay then reports those detections as `unknown_class`).
fn class_name(class_id: i64) -> String {
    match usize::try_from(class_id)
        .ok()
        .and_then(|c| c.checked_sub(1))
        .and_then(Category::from_index)
    {
        Some(c) => c.name().to_string(),
        None => class_id.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::parse_ground_truth;
    use crate::geometry::{Camera, PoseEstimate};
    use crate::real275::convert::{Detection, FrameKey, GroundTruth};
    use nalgebra::{Matrix3, Point3, Vector3};

    fn pose(x: f64) -> PoseEstimate {
        PoseEstimate {
            rotation: Matrix3::identity(),
            translation: Vector3::new(x, 0.0, 1.0),
            size: Vector3::repeat(0.1),
        }
    }

    fn detection(k: usize, class_id: i64, gt: Option<usize>, overlap: f64) -> Detection {
        Detection {
            id: format!("scene_4/0012/{k}"),
            class_id,
            pose: pose(k as f64),
            score: 0.5,
            points: vec![Point3::new(0.0, 0.0, 1.0)],
            ground_truth: gt,
            overlap,
        }
    }

    #[test]
    fn ground_truth_ids_handles_and_unknown_classes() {
        let gt = |instance_id, class_id, handle_visible| GroundTruth {
            instance_id,
            class_id,
            model: String::new(),
            pose: pose(10.0 + instance_id as f64),
            handle_visible,
        };
        let frame = Frame {
            key: FrameKey { scene: 4, frame: 12 },
            stamp: (4001, 200_000_000),
            camera: Camera::REAL275,
            // Two detections of the mug (the better overlap names it), one of nothing
            // in the label, one with a class id outside 1..6.
            detections: vec![
                detection(0, 6, Some(0), 0.6),
                detection(1, 6, Some(0), 0.9),
                detection(2, 4, None, 0.0),
                detection(3, 9, None, 0.0),
            ],
            ground_truth: vec![gt(1, 6, false), gt(2, 1, true), gt(3, 6, true)],
            meta_absent: 0,
            ground_truth_only: false,
        };
        let m = frame_messages(&frame);
        assert_eq!(
            m.camera_info.header.stamp,
            Time {
                sec: 4001,
                nanosec: 200_000_000
            }
        );
        assert_eq!(m.detections.detections[3].results[0].hypothesis.class_id, "9");
        assert_eq!(m.detections.detections[0].results[0].hypothesis.class_id, "mug");
        assert_eq!(
            m.clouds.clouds.iter().map(|c| c.id.as_str()).collect::<Vec<_>>(),
            ["scene_4/0012/0", "scene_4/0012/1", "scene_4/0012/2", "scene_4/0012/3"]
        );
        let (objects, failures) = parse_ground_truth(&m.ground_truth);
        assert!(failures.is_empty());
        let ids: Vec<&str> = objects.iter().map(|o| o.id.as_str()).collect();
        assert_eq!(ids, ["scene_4/0012/1", "scene_4/0012/gt_1", "scene_4/0012/gt_2"]);
        assert_eq!(
            objects.iter().map(|o| o.handle_visible).collect::<Vec<_>>(),
            [Some(false), None, Some(true)]
        );
        assert_eq!(objects[1].class, "bottle");
        assert!((objects[2].estimate.translation.x - 13.0).abs() < 1e-12);
        assert!(m
            .ground_truth
            .detections
            .iter()
            .all(|d| d.results[0].hypothesis.score == 1.0));
    }
}
