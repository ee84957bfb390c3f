//! Messages shared by the frame module's unit tests.

use super::{detection_message, Frame};
use crate::geometry::{Camera, PoseEstimate};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use crate::msgs::pointcloud::encode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::Detection3DArray;
use crate::status::StatusCode;
use nalgebra::{Matrix3, Point3, Vector3 as V3};

pub(crate) fn hdr(sec: i32) -> Header {
    Header {
        stamp: Time { sec, nanosec: 0 },
        frame_id: "cam".into(),
    }
}

pub(crate) fn est() -> PoseEstimate {
    PoseEstimate {
        rotation: Matrix3::identity(),
        translation: V3::new(0.0, 0.0, 1.0),
        size: V3::new(0.1, 0.2, 0.1),
    }
}

pub(crate) fn dets(sec: i32, ids: &[&str]) -> Detection3DArray {
    Detection3DArray {
        header: hdr(sec),
        detections: ids
            .iter()
            .map(|id| detection_message(&hdr(sec), id, "mug", &est(), 0.8))
            .collect(),
    }
}

pub(crate) fn clouds(sec: i32, ids: &[&str]) -> ObjectCloudArray {
    let pts = vec![Point3::new(0.0f32, 0.0, 1.0); 3];
    ObjectCloudArray {
        header: hdr(sec),
        clouds: ids
            .iter()
            .map(|id| ObjectCloud {
                id: id.to_string(),
                cloud: encode_xyz(hdr(sec), &pts),
            })
            .collect(),
    }
}

pub(crate) fn info() -> CameraInfo {
    CameraInfo::from_camera(hdr(0), &Camera::REAL275)
}

pub(crate) fn codes(f: &Frame) -> Vec<(String, StatusCode)> {
    f.failures.iter().map(|x| (x.id.clone(), x.code)).collect()
}
