//! Writing the converted frames into one bag in the replay layout.

use std::path::Path;

use super::dataset::{self, ConvertError, Options, Summary};
use super::messages::frame_messages;
use crate::bag::{BagError, BagWriter, Qos};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::ObjectCloudArray;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::vision_msgs::Detection3DArray;

/// The camera intrinsics topic.
pub const CAMERA_INFO_TOPIC: &str = "/camera/camera_info";
/// The per-frame object clouds.
pub const OBJECT_CLOUDS_TOPIC: &str = "/georef/object_clouds";
/// The initial estimates.
pub const DETECTIONS_TOPIC: &str = "/georef/detections";
/// The ground truth.
pub const GROUND_TRUTH_TOPIC: &str = "/georef/ground_truth";

/// Converts the selected frames into the bag at `out`, one frame in memory at a time.
/// Frames that cannot be read are skipped and listed in the summary; a write error
/// stops the conversion.
pub fn write_bag(
    opts: &Options,
    out: &Path,
    progress: impl FnMut(usize, usize),
) -> Result<Summary, ConvertError<BagError>> {
    // The inputs are checked before the output is created, so a bad invocation leaves
    // no empty bag behind.
    dataset::frame_list(opts)?;
    let mut bag = BagWriter::create(out).map_err(ConvertError::Sink)?;
    let qos = Qos::default();
    (|| {
        bag.add_topic::<CameraInfo>(CAMERA_INFO_TOPIC, &qos)?;
        bag.add_topic::<ObjectCloudArray>(OBJECT_CLOUDS_TOPIC, &qos)?;
        bag.add_topic::<Detection3DArray>(DETECTIONS_TOPIC, &qos)?;
        bag.add_topic::<Detection3DArray>(GROUND_TRUTH_TOPIC, &qos)
    })()
    .map_err(ConvertError::Sink)?;
    let summary = dataset::convert(
        opts,
        |frame| {
            let m = frame_messages(frame);
            let t = log_time(m.camera_info.header.stamp);
            bag.write(CAMERA_INFO_TOPIC, t, &m.camera_info)?;
            bag.write(OBJECT_CLOUDS_TOPIC, t, &m.clouds)?;
            bag.write(DETECTIONS_TOPIC, t, &m.detections)?;
            bag.write(GROUND_TRUTH_TOPIC, t, &m.ground_truth)
        },
        progress,
    )?;
    bag.finish().map_err(ConvertError::Sink)?;
    Ok(summary)
}

/// The MCAP log time of a frame's messages: its header stamp, as rosbag2 records it.
fn log_time(stamp: Time) -> u64 {
    stamp.as_nanos()
}
