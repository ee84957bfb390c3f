//! `visualization_msgs` (Jazzy): markers for RViz and Foxglove.

use super::builtin_interfaces::{Duration, DURATION};
use super::geometry_msgs::{Point, Pose, Vector3, POINT, POSE, VECTOR3};
use super::sensor_msgs::{CompressedImage, COMPRESSED_IMAGE};
use super::std_msgs::{ColorRGBA, Header, COLOR_RGBA, HEADER};
use super::{bytes, ros_message, Definition};
use serde::{Deserialize, Serialize};

/// `visualization_msgs/msg/UVCoordinate`: a texture coordinate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`: a mesh shipped inside the marker.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MeshFile {
    /// The file name (its extension tells the format).
    pub filename: String,
    /// The file's bytes.
    #[serde(with = "bytes")]
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker`, every Jazzy field.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace; (ns, id) identifies a marker.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// Shape ([`Marker::CUBE`], [`Marker::LINE_LIST`], …).
    #[serde(rename = "type")]
    pub type_: i32,
    /// [`Marker::ADD`], [`Marker::DELETE`] or [`Marker::DELETEALL`].
    pub action: i32,
    /// Pose of the shape.
    pub pose: Pose,
    /// Scale (for a line list, x is the line width).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRGBA,
    /// How long the marker lives; zero is forever.
    pub lifetime: Duration,
    /// Whether the marker follows its frame.
    pub frame_locked: bool,
    /// Points of list-type markers.
    pub points: Vec<Point>,
    /// Per-point colours.
    pub colors: Vec<ColorRGBA>,
    /// Texture URI.
    pub texture_resource: String,
    /// Embedded texture.
    pub texture: CompressedImage,
    /// Texture coordinates.
    pub uv_coordinates: Vec<UVCoordinate>,
    /// Text of a text marker.
    pub text: String,
    /// Mesh URI.
    pub mesh_resource: String,
    /// Embedded mesh.
    pub mesh_file: MeshFile,
    /// Whether to use the mesh's own materials.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// An arrow.
    pub const ARROW: i32 = 0;
    /// A box.
    pub const CUBE: i32 = 1;
    /// A sphere.
    pub const SPHERE: i32 = 2;
    /// A cylinder.
    pub const CYLINDER: i32 = 3;
    /// A polyline.
    pub const LINE_STRIP: i32 = 4;
    /// Line segments, one per pair of points.
    pub const LINE_LIST: i32 = 5;
    /// Boxes at points.
    pub const CUBE_LIST: i32 = 6;
    /// Spheres at points.
    pub const SPHERE_LIST: i32 = 7;
    /// Points.
    pub const POINTS: i32 = 8;
    /// Camera-facing text.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// A mesh.
    pub const MESH_RESOURCE: i32 = 10;
    /// Triangles.
    pub const TRIANGLE_LIST: i32 = 11;
    /// Arrows along points.
    pub const ARROW_STRIP: i32 = 12;
    /// Add or replace.
    pub const ADD: i32 = 0;
    /// Same as add.
    pub const MODIFY: i32 = 0;
    /// Delete this marker.
    pub const DELETE: i32 = 2;
    /// Delete every marker of the namespace.
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}

/// The definition of [`UVCoordinate`].
pub static UV_COORDINATE: Definition = Definition {
    package: "visualization_msgs",
    name: "UVCoordinate",
    text: "float32 u\nfloat32 v\n",
    deps: &[],
};

/// The definition of [`MeshFile`].
pub static MESH_FILE: Definition = Definition {
    package: "visualization_msgs",
    name: "MeshFile",
    text: "string filename\nuint8[] data\n",
    deps: &[],
};

/// The definition of [`Marker`].
pub static MARKER: Definition = Definition {
    package: "visualization_msgs",
    name: "Marker",
    text: "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
           int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
           int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
           int32 ARROW_STRIP=12\n\
           int32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
           std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
           geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
           builtin_interfaces/Duration lifetime\nbool frame_locked\n\
           geometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\n\
           string texture_resource\nsensor_msgs/CompressedImage texture\n\
           UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n\
           MeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    deps: &[
        &HEADER,
        &POSE,
        &VECTOR3,
        &COLOR_RGBA,
        &DURATION,
        &POINT,
        &COMPRESSED_IMAGE,
        &UV_COORDINATE,
        &MESH_FILE,
    ],
};

/// The definition of [`MarkerArray`].
pub static MARKER_ARRAY: Definition = Definition {
    package: "visualization_msgs",
    name: "MarkerArray",
    text: "Marker[] markers\n",
    deps: &[&MARKER],
};

ros_message!(UVCoordinate, UV_COORDINATE);
ros_message!(MeshFile, MESH_FILE);
ros_message!(Marker, MARKER);
ros_message!(MarkerArray, MARKER_ARRAY);
