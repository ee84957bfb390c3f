//! A converted [`Frame`] as the replay layout's messages.

use super::convert::{Frame, GroundTruth};
use crate::geometry::PoseEstimate;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use crate::msgs::geometry_msgs::{Pose, PoseWithCovariance};
use crate::msgs::pointcloud::encode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::{BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose};

/// The coordinate frame of every message: REAL275 clouds and poses are in the depth
/// camera's optical frame.
pub const FRAME_ID: &str = "camera_color_optical_frame";

/// The class id of the extra hypothesis that carries a mug's handle visibility in
/// ground truth (score 1.0 visible, 0.0 not).
pub const HANDLE_VISIBLE: &str = "handle_visible";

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

/// The id a ground-truth instance carries: the id of the detection paired with it
/// (the best-overlapping one when several are), or `scene_N/XXXX/gt<instance_id>`
/// for an instance no detection found.
pub fn ground_truth_id(frame: &Frame, index: usize) -> String {
    frame
        .detections
        .iter()
        .filter(|d| d.ground_truth == Some(index))
        .max_by(|a, b| a.overlap.total_cmp(&b.overlap))
        .map(|d| d.id.clone())
        .unwrap_or_else(|| format!("{}/gt{}", frame.key, frame.ground_truth[index].instance_id))
}

/// Builds the frame's messages.
pub fn frame_messages(frame: &Frame) -> FrameMessages {
    let (sec, nanosec) = frame.stamp;
    let header = Header { stamp: Time { sec, nanosec }, frame_id: FRAME_ID.to_string() };
    let clouds = ObjectCloudArray {
        header: header.clone(),
        clouds: frame
            .detections
            .iter()
            .map(|d| ObjectCloud { id: d.id.clone(), cloud: encode_xyz(header.clone(), &d.points) })
            .collect(),
    };
    let detections = Detection3DArray {
        header: header.clone(),
        detections: frame
            .detections
            .iter()
            .map(|d| detection(&header, &d.id, &class_name(d.class_id), d.score, &d.pose))
            .collect(),
    };
    let ground_truth = Detection3DArray {
        header: header.clone(),
        detections: frame
            .ground_truth
            .iter()
            .enumerate()
            .map(|(i, g)| ground_truth(&header, &ground_truth_id(frame, i), g))
            .collect(),
    };
    FrameMessages { camera_info: CameraInfo::from_camera(header, &frame.camera), clouds, detections, ground_truth }
}

/// The category name of a NOCS class id, or the number itself for ids outside 1..6
/// (replay then reports those detections as `unknown_class`).
fn class_name(class_id: i64) -> String {
    match usize::try_from(class_id).ok().and_then(|c| c.checked_sub(1)).and_then(crate::geometry::Category::from_index) {
        Some(c) => c.name().to_string(),
        None => class_id.to_string(),
    }
}

fn detection(header: &Header, id: &str, class: &str, score: f64, pose: &PoseEstimate) -> Detection3D {
    let p = Pose::from_rotation_translation(&pose.rotation, &pose.translation);
    Detection3D {
        header: header.clone(),
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis { class_id: class.to_string(), score },
            pose: PoseWithCovariance { pose: p, ..PoseWithCovariance::default() },
        }],
        bbox: BoundingBox3D { center: p, size: pose.size.into() },
        id: id.to_string(),
    }
}

fn ground_truth(header: &Header, id: &str, g: &GroundTruth) -> Detection3D {
    let mut d = detection(header, id, &class_name(g.class_id), 1.0, &g.pose);
    if g.category() == Some(crate::geometry::Category::Mug) {
        d.results.push(ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis {
                class_id: HANDLE_VISIBLE.to_string(),
                score: if g.handle_visible { 1.0 } else { 0.0 },
            },
            pose: d.results[0].pose.clone(),
        });
    }
    d
}
