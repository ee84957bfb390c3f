//! Pinhole camera intrinsics.

/// Pinhole intrinsics of the depth camera the clouds were measured with.
///
/// Only `fx` and `fy` enter the refinement (the translation update works in image
/// space); the rest serves rendering and back-projection.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// The REAL275 camera (640x480), as in the NOCS tooling.
    pub const REAL275: Camera = Camera {
        fx: 591.0125,
        fy: 590.16775,
        cx: 322.525,
        cy: 244.11084,
        width: 640,
        height: 480,
    };
}
