//! `geometry_msgs`: points, orientations and poses (f64, metres).

use super::{big_array, ros_message, Definition};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3 as NVector3};
use serde::{Deserialize, Serialize};

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (the ROS default is the identity, w = 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseWithCovariance` (row-major 6x6 over x, y, z, rot x, y, z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its covariance; all zeros when unknown.
    #[serde(with = "big_array")]
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        PoseWithCovariance {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

impl From<NVector3<f64>> for Vector3 {
    fn from(v: NVector3<f64>) -> Self {
        Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

impl From<Vector3> for NVector3<f64> {
    fn from(v: Vector3) -> Self {
        NVector3::new(v.x, v.y, v.z)
    }
}

impl Pose {
    /// The pose of a rotation matrix (columns = object axes in the parent frame) and a
    /// translation. The matrix is re-orthonormalized on the way to a unit quaternion.
    pub fn from_rotation_translation(rotation: &Matrix3<f64>, translation: &NVector3<f64>) -> Pose {
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(rotation));
        Pose {
            position: Point {
                x: translation.x,
                y: translation.y,
                z: translation.z,
            },
            orientation: Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        }
    }

    /// The rotation matrix and translation of this pose, or `None` when the quaternion
    /// is not finite or is (near) zero and so names no rotation. Non-unit quaternions
    /// are normalized, as tf2 does.
    pub fn to_rotation_translation(&self) -> Option<(Matrix3<f64>, NVector3<f64>)> {
        let o = &self.orientation;
        let q = nalgebra::Quaternion::new(o.w, o.x, o.y, o.z);
        let t = NVector3::new(self.position.x, self.position.y, self.position.z);
        if !(q.coords.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite())) {
            return None;
        }
        let norm = q.norm();
        if norm < 1e-6 {
            return None;
        }
        let unit = UnitQuaternion::new_unchecked(q / norm);
        Some((unit.to_rotation_matrix().into_inner(), t))
    }
}

/// The definition of [`Point`].
pub static POINT: Definition = Definition {
    package: "geometry_msgs",
    name: "Point",
    text: "float64 x\nfloat64 y\nfloat64 z\n",
    deps: &[],
};

/// The definition of [`Vector3`].
pub static VECTOR3: Definition = Definition {
    package: "geometry_msgs",
    name: "Vector3",
    text: "float64 x\nfloat64 y\nfloat64 z\n",
    deps: &[],
};

/// The definition of [`Quaternion`].
pub static QUATERNION: Definition = Definition {
    package: "geometry_msgs",
    name: "Quaternion",
    text: "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    deps: &[],
};

/// The definition of [`Pose`].
pub static POSE: Definition = Definition {
    package: "geometry_msgs",
    name: "Pose",
    text: "Point position\nQuaternion orientation\n",
    deps: &[&POINT, &QUATERNION],
};

/// The definition of [`PoseWithCovariance`].
pub static POSE_WITH_COVARIANCE: Definition = Definition {
    package: "geometry_msgs",
    name: "PoseWithCovariance",
    text: "Pose pose\nfloat64[36] covariance\n",
    deps: &[&POSE],
};

ros_message!(Point, POINT);
ros_message!(Vector3, VECTOR3);
ros_message!(Quaternion, QUATERNION);
ros_message!(Pose, POSE);
ros_message!(PoseWithCovariance, POSE_WITH_COVARIANCE);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_round_trips_and_bad_quaternions_are_refused() {
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner();
        let t = NVector3::new(0.1, -0.2, 0.7);
        let pose = Pose::from_rotation_translation(&r, &t);
        let (r2, t2) = pose.to_rotation_translation().unwrap();
        assert!((r - r2).abs().max() < 1e-12);
        assert_eq!(t, t2);
        let mut zero = pose;
        zero.orientation = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(zero.to_rotation_translation().is_none());
        let mut nan = pose;
        nan.position.x = f64::NAN;
        assert!(nan.to_rotation_translation().is_none());
    }
}
