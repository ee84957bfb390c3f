//! `georef_msgs`: our own messages, mirroring the `msg/` interface package.

use super::builtin_interfaces::{Duration, DURATION};
use super::sensor_msgs::{PointCloud2, POINT_CLOUD2};
use super::std_msgs::{Header, HEADER};
use super::{ros_message, Definition};
use crate::status::StatusCode;
use serde::{Deserialize, Serialize};

/// `georef_msgs/msg/ObjectCloud`: the segmented cloud of one detection.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectCloud {
    /// The detection id it belongs to.
    pub id: String,
    /// The object's points, camera frame, metres.
    pub cloud: PointCloud2,
}

/// `georef_msgs/msg/ObjectCloudArray`: every object cloud of one frame.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectCloudArray {
    /// The frame's header (same stamp as its detections).
    pub header: Header,
    /// One cloud per detection.
    pub clouds: Vec<ObjectCloud>,
}

/// `georef_msgs/msg/RefinementStatus`: the outcome for one detection.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RefinementStatus {
    /// The frame's header.
    pub header: Header,
    /// The detection (or orphan cloud) id.
    pub id: String,
    /// The class id as received.
    pub class_id: String,
    /// A [`StatusCode`] value (the `.msg` constants).
    pub code: u8,
    /// Why, when not OK.
    pub reason: String,
    /// Iterations run.
    pub iterations: u32,
    /// Rotation change of each iteration, degrees.
    pub rotation_change_deg: Vec<f64>,
    /// Translation change of each iteration, metres.
    pub translation_change_m: Vec<f64>,
    /// Time spent on the frame's batch.
    pub elapsed: Duration,
    /// [`SOURCE_DETECTION`] or [`SOURCE_TRACK`]: where the initial estimate came from.
    pub init_source: u8,
    /// Frames of this id since its last detection (0 on a detection).
    pub frames_since_detection: u32,
    /// Fraction of the observed points within 1 cm of the prior placed by the refined
    /// pose ([`crate::refine::Fit`]; 0 when not refined).
    pub fit_inlier_fraction: f64,
    /// The observed points' mean distance to it, each capped at 3 cm, metres (0 when
    /// not refined).
    pub fit_mean_distance_m: f64,
}

/// `init_source`: the initial estimate is the frame's detection.
pub const SOURCE_DETECTION: u8 = 0;
/// `init_source`: the initial estimate is the id's previous refined pose (tracking).
pub const SOURCE_TRACK: u8 = 1;

impl RefinementStatus {
    /// The code as a [`StatusCode`], `None` for a value no constant names.
    pub fn status_code(&self) -> Option<StatusCode> {
        STATUS_CODES.iter().copied().find(|c| *c as u8 == self.code)
    }
}

/// Every [`StatusCode`], in value order (the `.msg` constants).
pub const STATUS_CODES: [StatusCode; 13] = [
    StatusCode::Ok,
    StatusCode::EmptyCloud,
    StatusCode::UnknownClass,
    StatusCode::BadPose,
    StatusCode::BadSize,
    StatusCode::NoCloud,
    StatusCode::NoDetection,
    StatusCode::MalformedCloud,
    StatusCode::Timeout,
    StatusCode::Dropped,
    StatusCode::NoCameraInfo,
    StatusCode::Internal,
    StatusCode::TrackLost,
];

/// The definition of [`ObjectCloud`] (the interface package's file).
pub static OBJECT_CLOUD: Definition = Definition {
    package: "georef_msgs",
    name: "ObjectCloud",
    text: include_str!("../../msg/msg/ObjectCloud.msg"),
    deps: &[&POINT_CLOUD2],
};

/// The definition of [`ObjectCloudArray`] (the interface package's file).
pub static OBJECT_CLOUD_ARRAY: Definition = Definition {
    package: "georef_msgs",
    name: "ObjectCloudArray",
    text: include_str!("../../msg/msg/ObjectCloudArray.msg"),
    deps: &[&HEADER, &OBJECT_CLOUD],
};

/// The definition of [`RefinementStatus`] (the interface package's file).
pub static REFINEMENT_STATUS: Definition = Definition {
    package: "georef_msgs",
    name: "RefinementStatus",
    text: include_str!("../../msg/msg/RefinementStatus.msg"),
    deps: &[&HEADER, &DURATION],
};

ros_message!(ObjectCloud, OBJECT_CLOUD);
ros_message!(ObjectCloudArray, OBJECT_CLOUD_ARRAY);
ros_message!(RefinementStatus, REFINEMENT_STATUS);

#[cfg(test)]
mod tests {
    use super::*;

    /// The `.msg` constants must be the `StatusCode` values, name for name, and the
    /// `SOURCE_*` constants ours.
    #[test]
    fn status_constants_match_status_codes() {
        let mut constants = Vec::new();
        let mut sources = Vec::new();
        for line in REFINEMENT_STATUS.text.lines() {
            let line = line.split('#').next().unwrap().trim();
            if let Some((lhs, value)) = line.split_once('=') {
                let name = lhs.split_whitespace().nth(1).unwrap().to_string();
                let value = value.trim().parse::<u8>().unwrap();
                if name.starts_with("SOURCE_") {
                    sources.push((name, value));
                } else {
                    constants.push((name, value));
                }
            }
        }
        assert_eq!(
            sources,
            [
                ("SOURCE_DETECTION".to_string(), SOURCE_DETECTION),
                ("SOURCE_TRACK".to_string(), SOURCE_TRACK)
            ]
        );
        let expected: Vec<(String, u8)> = STATUS_CODES
            .iter()
            .map(|c| (c.name().to_ascii_uppercase(), *c as u8))
            .collect();
        assert_eq!(constants, expected);
        // A new StatusCode variant breaks this match until STATUS_CODES lists it.
        for c in STATUS_CODES {
            match c {
                StatusCode::Ok
                | StatusCode::EmptyCloud
                | StatusCode::UnknownClass
                | StatusCode::BadPose
                | StatusCode::BadSize
                | StatusCode::NoCloud
                | StatusCode::NoDetection
                | StatusCode::MalformedCloud
                | StatusCode::Timeout
                | StatusCode::Dropped
                | StatusCode::NoCameraInfo
                | StatusCode::Internal
                | StatusCode::TrackLost => {}
            }
        }
        let s = RefinementStatus {
            code: 7,
            ..Default::default()
        };
        assert_eq!(s.status_code(), Some(StatusCode::MalformedCloud));
        let s = RefinementStatus {
            code: 200,
            ..Default::default()
        };
        assert_eq!(s.status_code(), None);
    }
}
