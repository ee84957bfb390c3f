//! Pairing camera_info, object clouds and detections into frames, and turning a
//! frame's refinement results into the output messages. Shared by `georef replay`
//! (messages from a bag) and the node (messages from DDS): nothing here knows where the
//! messages came from or what time it is; the caller drives [`Pairer::expire`].
//!
//! The layout (see `docs/bag-layout.md`):
//! - `/camera/camera_info` (sensor_msgs/CameraInfo): the latest one serves every frame;
//! - `/georef/object_clouds` (georef_msgs/ObjectCloudArray) and `/georef/detections`
//!   (vision_msgs/Detection3DArray) pair by exact header stamp; inside a frame each
//!   detection pairs with the cloud of the same id;
//! - a detection's initial pose is `results[0].pose.pose`, its size `bbox.size`, its
//!   class `results[0].hypothesis.class_id`, its score `results[0].hypothesis.score`;
//! - `/georef/ground_truth` (Detection3DArray) has the same fields with score 1 and, for
//!   mugs, `results[1].hypothesis = {class_id: "handle_visible", score: 1 or 0}`.

mod detection;
mod output;
mod pairing;
#[cfg(test)]
mod test_util;

pub use detection::{
    detection_message, ground_truth_message, parse_detection, parse_ground_truth,
    GroundTruthObject, ParsedDetection,
};
pub use output::{frame_outputs, pose_change, FrameOutput};
pub use pairing::{Failure, Frame, Pairer};

/// Camera intrinsics (input).
pub const TOPIC_CAMERA_INFO: &str = "/camera/camera_info";
/// Segmented object clouds (input).
pub const TOPIC_OBJECT_CLOUDS: &str = "/georef/object_clouds";
/// Initial detections (input).
pub const TOPIC_DETECTIONS: &str = "/georef/detections";
/// Ground truth for the metrics (optional input).
pub const TOPIC_GROUND_TRUTH: &str = "/georef/ground_truth";
/// Refined detections (output).
pub const TOPIC_REFINED: &str = "/georef/refined";
/// One RefinementStatus per detection (output).
pub const TOPIC_STATUS: &str = "/georef/status";
/// Wireframes of the refined boxes (output).
pub const TOPIC_MARKERS: &str = "/georef/markers";

/// The `class_id` of the ground truth's second hypothesis telling whether a mug's handle
/// is visible (score 1) or not (score 0).
pub const HANDLE_VISIBLE: &str = "handle_visible";
