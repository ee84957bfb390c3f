//! A 6D pose plus metric size: what detectors give us and what we publish.

use nalgebra::{Matrix3, Point3, Vector3};

/// A pose and size estimate of one object in the camera frame (metres).
///
/// `rotation` maps object (NOCS canonical) axes into the camera frame: its columns are
/// the object's axes. `size` is the tight box extent along those axes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseEstimate {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
    pub size: Vector3<f64>,
}

impl PoseEstimate {
    /// The eight corners of the posed box, in the camera frame.
    pub fn box_corners(&self) -> [Point3<f64>; 8] {
        let h = self.size * 0.5;
        let mut out = [Point3::origin(); 8];
        for (i, c) in out.iter_mut().enumerate() {
            let local = Vector3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            );
            *c = Point3::from(self.rotation * local + self.translation);
        }
        out
    }

    /// The 4x4 homogeneous transform object → camera (no scale), row-major.
    pub fn matrix4(&self) -> [[f64; 4]; 4] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)], t.x],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)], t.y],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)], t.z],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
}
