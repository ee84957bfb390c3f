//! `std_msgs`: the header and colours.

use super::builtin_interfaces::{Time, TIME};
use super::{ros_message, Definition};
use serde::{Deserialize, Serialize};

/// `std_msgs/msg/Header`: when and in which frame the data was measured.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time; frames pair by exact equality of this stamp.
    pub stamp: Time,
    /// The coordinate frame (`camera_color_optical_frame`).
    pub frame_id: String,
}

/// `std_msgs/msg/ColorRGBA`, components in `[0, 1]`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// The definition of [`Header`].
pub static HEADER: Definition = Definition {
    package: "std_msgs",
    name: "Header",
    text: "builtin_interfaces/Time stamp\nstring frame_id\n",
    deps: &[&TIME],
};

/// The definition of [`ColorRGBA`].
pub static COLOR_RGBA: Definition = Definition {
    package: "std_msgs",
    name: "ColorRGBA",
    text: "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    deps: &[],
};

ros_message!(Header, HEADER);
ros_message!(ColorRGBA, COLOR_RGBA);
