//! `sensor_msgs`: point clouds and camera intrinsics.

use super::std_msgs::{Header, HEADER};
use super::{bytes, ros_message, Definition};
use serde::{Deserialize, Serialize};

/// `sensor_msgs/msg/PointField`: one named channel of a point's record.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PointField {
    /// The channel name (`x`, `rgb`, …).
    pub name: String,
    /// Byte offset within a point's record.
    pub offset: u32,
    /// One of the datatype constants ([`PointField::FLOAT32`] …).
    pub datatype: u8,
    /// Elements in the channel.
    pub count: u32,
}

impl PointField {
    /// `int8`.
    pub const INT8: u8 = 1;
    /// `uint8`.
    pub const UINT8: u8 = 2;
    /// `int16`.
    pub const INT16: u8 = 3;
    /// `uint16`.
    pub const UINT16: u8 = 4;
    /// `int32`.
    pub const INT32: u8 = 5;
    /// `uint32`.
    pub const UINT32: u8 = 6;
    /// `float32`.
    pub const FLOAT32: u8 = 7;
    /// `float64`.
    pub const FLOAT64: u8 = 8;

    /// Bytes per element of a datatype, `None` for an undefined datatype.
    pub fn datatype_size(datatype: u8) -> Option<u32> {
        match datatype {
            Self::INT8 | Self::UINT8 => Some(1),
            Self::INT16 | Self::UINT16 => Some(2),
            Self::INT32 | Self::UINT32 | Self::FLOAT32 => Some(4),
            Self::FLOAT64 => Some(8),
            _ => None,
        }
    }
}

/// `sensor_msgs/msg/PointCloud2`: points as fixed-size records in a byte blob.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PointCloud2 {
    /// Stamp and frame of the measurement.
    pub header: Header,
    /// Rows (1 for an unordered cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The record layout.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point record.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The records, `row_step * height` bytes.
    #[serde(with = "bytes")]
    pub data: Vec<u8>,
    /// True when no point is invalid (NaN).
    pub is_dense: bool,
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost pixel of the region.
    pub x_offset: u32,
    /// Topmost pixel of the region.
    pub y_offset: u32,
    /// Height in pixels.
    pub height: u32,
    /// Width in pixels.
    pub width: u32,
    /// Whether the region should be rectified.
    pub do_rectify: bool,
}

/// `sensor_msgs/msg/CameraInfo`: intrinsics and distortion of a camera.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and optical frame.
    pub header: Header,
    /// Image height, pixels.
    pub height: u32,
    /// Image width, pixels.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, … (empty when there is no distortion).
    pub distortion_model: String,
    /// Distortion parameters.
    pub d: Vec<f64>,
    /// Row-major 3x3 intrinsic matrix `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub k: [f64; 9],
    /// Row-major rectification rotation.
    pub r: [f64; 9],
    /// Row-major 3x4 projection matrix.
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// A distortion-free camera_info for the given intrinsics.
    pub fn from_camera(header: Header, camera: &crate::geometry::Camera) -> CameraInfo {
        let c = camera;
        CameraInfo {
            header,
            height: c.height,
            width: c.width,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        }
    }

    /// The intrinsics in `k`, or a reason when they cannot serve (non-finite or
    /// non-positive focal lengths).
    pub fn camera(&self) -> Result<crate::geometry::Camera, String> {
        let (fx, fy, cx, cy) = (self.k[0], self.k[4], self.k[2], self.k[5]);
        if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
            return Err(format!(
                "camera_info has unusable focal lengths fx={fx} fy={fy}"
            ));
        }
        if !(cx.is_finite() && cy.is_finite()) {
            return Err(format!(
                "camera_info has a non-finite principal point ({cx}, {cy})"
            ));
        }
        Ok(crate::geometry::Camera {
            fx,
            fy,
            cx,
            cy,
            width: self.width,
            height: self.height,
        })
    }
}

/// `sensor_msgs/msg/CompressedImage` (used inside Marker as its texture).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg`, `png`, …
    pub format: String,
    /// The compressed image.
    #[serde(with = "bytes")]
    pub data: Vec<u8>,
}

/// The definition of [`PointField`].
pub static POINT_FIELD: Definition = Definition {
    package: "sensor_msgs",
    name: "PointField",
    text: "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\n\
           uint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
           string name\nuint32 offset\nuint8  datatype\nuint32 count\n",
    deps: &[],
};

/// The definition of [`PointCloud2`].
pub static POINT_CLOUD2: Definition = Definition {
    package: "sensor_msgs",
    name: "PointCloud2",
    text: "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
           bool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\n\
           bool is_dense\n",
    deps: &[&HEADER, &POINT_FIELD],
};

/// The definition of [`RegionOfInterest`].
pub static REGION_OF_INTEREST: Definition = Definition {
    package: "sensor_msgs",
    name: "RegionOfInterest",
    text: "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
    deps: &[],
};

/// The definition of [`CameraInfo`].
pub static CAMERA_INFO: Definition = Definition {
    package: "sensor_msgs",
    name: "CameraInfo",
    text: "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n\
           float64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\nuint32 binning_x\n\
           uint32 binning_y\nRegionOfInterest roi\n",
    deps: &[&HEADER, &REGION_OF_INTEREST],
};

/// The definition of [`CompressedImage`].
pub static COMPRESSED_IMAGE: Definition = Definition {
    package: "sensor_msgs",
    name: "CompressedImage",
    text: "std_msgs/Header header\nstring format\nuint8[] data\n",
    deps: &[&HEADER],
};

ros_message!(PointField, POINT_FIELD);
ros_message!(PointCloud2, POINT_CLOUD2);
ros_message!(RegionOfInterest, REGION_OF_INTEREST);
ros_message!(CameraInfo, CAMERA_INFO);
ros_message!(CompressedImage, COMPRESSED_IMAGE);
