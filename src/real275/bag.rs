//! Writing the converted frames into one bag in the replay layout.

use std::path::Path;

use super::dataset::{self, ConvertError, Options, Summary};
use super::messages::frame_messages;
use crate::bag::{BagError, BagWriter, Qos};
use crate::frame::{TOPIC_CAMERA_INFO, TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::ObjectCloudArray;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::vision_msgs::Detection3DArray;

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
    // Ground-truth-only bags (the train split) have no initial detections to write.
    let with_detections = opts.init.is_some();
    (|| {
        bag.add_topic::<CameraInfo>(TOPIC_CAMERA_INFO, &qos)?;
        bag.add_topic::<ObjectCloudArray>(TOPIC_OBJECT_CLOUDS, &qos)?;
        if with_detections {
            bag.add_topic::<Detection3DArray>(TOPIC_DETECTIONS, &qos)?;
        }
        bag.add_topic::<Detection3DArray>(TOPIC_GROUND_TRUTH, &qos)
    })()
    .map_err(ConvertError::Sink)?;
    let summary = dataset::convert(
        opts,
        |frame| {
            let m = frame_messages(frame);
            let t = log_time(m.camera_info.header.stamp);
            bag.write(TOPIC_CAMERA_INFO, t, &m.camera_info)?;
            bag.write(TOPIC_OBJECT_CLOUDS, t, &m.clouds)?;
            if !frame.ground_truth_only {
                bag.write(TOPIC_DETECTIONS, t, &m.detections)?;
            }
            bag.write(TOPIC_GROUND_TRUTH, t, &m.ground_truth)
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
