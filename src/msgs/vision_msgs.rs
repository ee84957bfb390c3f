//! `vision_msgs` (4.x, as shipped with Jazzy): 3D detections.

use super::geometry_msgs::{
    Pose, PoseWithCovariance, Vector3, POSE, POSE_WITH_COVARIANCE, VECTOR3,
};
use super::std_msgs::{Header, HEADER};
use super::{ros_message, Definition};
use serde::{Deserialize, Serialize};

/// `vision_msgs/msg/ObjectHypothesis`: a class and its score.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    /// The class (for georef: a category name, `mug`).
    pub class_id: String,
    /// Confidence in `[0, 1]`.
    pub score: f64,
}

/// `vision_msgs/msg/ObjectHypothesisWithPose`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    /// Class and score.
    pub hypothesis: ObjectHypothesis,
    /// The object's pose under this hypothesis.
    pub pose: PoseWithCovariance,
}

/// `vision_msgs/msg/BoundingBox3D`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox3D {
    /// Box centre and orientation.
    pub center: Pose,
    /// Full extent along the box's axes, metres.
    pub size: Vector3,
}

/// `vision_msgs/msg/Detection3D`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection3D {
    /// Stamp and frame.
    pub header: Header,
    /// Class hypotheses with poses.
    pub results: Vec<ObjectHypothesisWithPose>,
    /// The box around the object.
    pub bbox: BoundingBox3D,
    /// The detection id.
    pub id: String,
}

/// `vision_msgs/msg/Detection3DArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection3DArray {
    /// Stamp and frame of the detections.
    pub header: Header,
    /// The detections.
    pub detections: Vec<Detection3D>,
}

/// The definition of [`ObjectHypothesis`].
pub static OBJECT_HYPOTHESIS: Definition = Definition {
    package: "vision_msgs",
    name: "ObjectHypothesis",
    text: "string class_id\nfloat64 score\n",
    deps: &[],
};

/// The definition of [`ObjectHypothesisWithPose`].
pub static OBJECT_HYPOTHESIS_WITH_POSE: Definition = Definition {
    package: "vision_msgs",
    name: "ObjectHypothesisWithPose",
    text: "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    deps: &[&OBJECT_HYPOTHESIS, &POSE_WITH_COVARIANCE],
};

/// The definition of [`BoundingBox3D`].
pub static BOUNDING_BOX3D: Definition = Definition {
    package: "vision_msgs",
    name: "BoundingBox3D",
    text: "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    deps: &[&POSE, &VECTOR3],
};

/// The definition of [`Detection3D`].
pub static DETECTION3D: Definition = Definition {
    package: "vision_msgs",
    name: "Detection3D",
    text: "std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox3D bbox\nstring id\n",
    deps: &[&HEADER, &OBJECT_HYPOTHESIS_WITH_POSE, &BOUNDING_BOX3D],
};

/// The definition of [`Detection3DArray`].
pub static DETECTION3D_ARRAY: Definition = Definition {
    package: "vision_msgs",
    name: "Detection3DArray",
    text: "std_msgs/Header header\nDetection3D[] detections\n",
    deps: &[&HEADER, &DETECTION3D],
};

ros_message!(ObjectHypothesis, OBJECT_HYPOTHESIS);
ros_message!(ObjectHypothesisWithPose, OBJECT_HYPOTHESIS_WITH_POSE);
ros_message!(BoundingBox3D, BOUNDING_BOX3D);
ros_message!(Detection3D, DETECTION3D);
ros_message!(Detection3DArray, DETECTION3D_ARRAY);
