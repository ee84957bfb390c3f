//! Geometry shared by every stage: object categories and pose estimates.
//!
//! Nothing here knows about ROS messages or tensors; poses are nalgebra f64.

pub mod camera;
pub mod category;
pub mod ply;
pub mod pose;

pub use camera::Camera;
pub use category::Category;
pub use pose::PoseEstimate;
