//! Per-detection outcome codes, shared by the refiner, replay and the node.
//!
//! The numeric values are the constants of `georef_msgs/msg/RefinementStatus.msg`.

/// Why a detection was, or was not, refined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum StatusCode {
    /// Refined.
    Ok = 0,
    /// The object's cloud had no usable (finite) point.
    EmptyCloud = 1,
    /// The class id names none of the six categories, or no prior is loaded for it.
    UnknownClass = 2,
    /// The initial rotation or translation is unusable (non-finite, not a rotation).
    BadPose = 3,
    /// The initial size is zero, negative or non-finite.
    BadSize = 4,
    /// A detection arrived without a matching object cloud.
    NoCloud = 5,
    /// An object cloud arrived without a matching detection.
    NoDetection = 6,
    /// The PointCloud2 could not be decoded.
    MalformedCloud = 7,
    /// Its frame's other messages never arrived within the pairing wait.
    Timeout = 8,
    /// Dropped under overload (frame policy `latest`).
    Dropped = 9,
    /// No camera_info was available for the frame.
    NoCameraInfo = 10,
    /// The network produced a non-finite estimate or failed internally.
    Internal = 11,
    /// A track ended (tracking mode): it aged out, its cloud disappeared, or its
    /// refined pose fitted the cloud too poorly; the id is not published until a
    /// detection re-seeds it.
    TrackLost = 12,
}

impl StatusCode {
    /// The lowercase name used in summaries and logs.
    pub fn name(self) -> &'static str {
        match self {
            StatusCode::Ok => "ok",
            StatusCode::EmptyCloud => "empty_cloud",
            StatusCode::UnknownClass => "unknown_class",
            StatusCode::BadPose => "bad_pose",
            StatusCode::BadSize => "bad_size",
            StatusCode::NoCloud => "no_cloud",
            StatusCode::NoDetection => "no_detection",
            StatusCode::MalformedCloud => "malformed_cloud",
            StatusCode::Timeout => "timeout",
            StatusCode::Dropped => "dropped",
            StatusCode::NoCameraInfo => "no_camera_info",
            StatusCode::Internal => "internal",
            StatusCode::TrackLost => "track_lost",
        }
    }
}
