//! The JSON results file that `georef eval --json` scores, and pose validation.
//!
//! ```json
//! {"frames": [{"id": "scene_1/0000",
//!   "gt":   [{"class": "mug", "pose": [[r, r, r, x], [r, r, r, y], [r, r, r, z], [0, 0, 0, 1]],
//!             "size": [sx, sy, sz], "handle_visible": true}],
//!   "pred": [{"class": "mug", "pose": [[...]], "size": [...], "score": 0.9}]}]}
//! ```
//! Poses are row-major object → camera transforms in metres without scale; sizes are the
//! box extents in metres. `handle_visible` defaults to true (the release's default) and
//! matters for mugs only. Every problem is reported with the frame it is in.

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

use super::{FrameEval, GroundTruth, Prediction};
use crate::geometry::{Category, PoseEstimate};

/// How far `RᵀR` may be from the identity (largest entry) and `det R` from 1: loose
/// enough for poses printed with six decimals, tight enough to reject scaled `sRT`.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// Why a pose or size is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// The matrix has a non-finite entry.
    #[error("pose has a non-finite entry")]
    NonFinite,
    /// A 4x4 pose's last row is not [0, 0, 0, 1].
    #[error("pose's last row must be [0, 0, 0, 1], got {0:?}")]
    LastRow([f64; 4]),
    /// The 3x3 part is not a proper rotation.
    #[error(
        "pose's 3x3 part is not a rotation (max |RᵀR − I| = {orthonormality:.3e}, det = {det:.6}); \
         poses must be rotation + translation in metres, without scale"
    )]
    NotRotation {
        /// The largest entry of `|RᵀR − I|`.
        orthonormality: f64,
        /// The determinant.
        det: f64,
    },
    /// A size component is non-finite or negative (zero for ground truth).
    #[error("size must be {expected} finite numbers in metres, got {got:?}")]
    BadSize {
        /// "non-negative" or "positive".
        expected: &'static str,
        /// The size given.
        got: [f64; 3],
    },
}

/// Why a results file cannot be scored.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The text is not JSON of the expected top-level shape.
    #[error("not a results file ({{\"frames\": [...]}}): {0}")]
    Json(#[from] serde_json::Error),
    /// A frame is malformed.
    #[error("frame {frame}: {reason}")]
    Frame {
        /// The frame's id (or its position when it has none).
        frame: String,
        /// What is wrong.
        reason: String,
    },
}

/// Checks that `r` is a proper rotation within [`ROTATION_TOLERANCE`].
pub fn check_rotation(r: &Matrix3<f64>) -> Result<(), PoseError> {
    if r.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    let orthonormality = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if orthonormality > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(PoseError::NotRotation {
            orthonormality,
            det,
        });
    }
    Ok(())
}

/// Checks a size: finite, and positive (`strict`) or non-negative.
pub fn check_size(size: &Vector3<f64>, strict: bool) -> Result<(), PoseError> {
    let ok = size
        .iter()
        .all(|&v| v.is_finite() && if strict { v > 0.0 } else { v >= 0.0 });
    if ok {
        Ok(())
    } else {
        Err(PoseError::BadSize {
            expected: if strict { "positive" } else { "non-negative" },
            got: [size.x, size.y, size.z],
        })
    }
}

/// A pose estimate from a row-major 4x4 transform (rotation + translation, no scale) and
/// a size; the size is checked for finiteness only.
pub fn pose_from_matrix4(m: &[[f64; 4]; 4], size: Vector3<f64>) -> Result<PoseEstimate, PoseError> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(PoseError::LastRow(m[3]));
    }
    let rotation = Matrix3::from_fn(|i, j| m[i][j]);
    check_rotation(&rotation)?;
    check_size(&size, false)?;
    Ok(PoseEstimate {
        rotation,
        translation: Vector3::new(m[0][3], m[1][3], m[2][3]),
        size,
    })
}

#[derive(Deserialize)]
struct FileJson {
    frames: Vec<serde_json::Value>,
}

/// A frame without its `id`, which is read first to name the frame in errors.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameJson {
    #[serde(default)]
    gt: Vec<serde_json::Value>,
    #[serde(default)]
    pred: Vec<serde_json::Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GtJson {
    class: String,
    pose: Vec<Vec<f64>>,
    size: Vec<f64>,
    #[serde(default = "visible")]
    handle_visible: bool,
}

fn visible() -> bool {
    true
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PredJson {
    class: String,
    pose: Vec<Vec<f64>>,
    size: Vec<f64>,
    score: f64,
}

/// The frame's name for messages: its id (string or number) or its position.
fn frame_name(value: &serde_json::Value, index: usize) -> String {
    match value.get("id") {
        Some(serde_json::Value::String(s)) => format!("{s:?}"),
        Some(serde_json::Value::Number(n)) => n.to_string(),
        _ => format!("#{index} (no id)"),
    }
}

/// Validates one object's class, pose and size.
fn object(
    class: &str,
    pose: &[Vec<f64>],
    size: &[f64],
    strict_size: bool,
) -> Result<(Category, PoseEstimate), String> {
    let category: Category = class.parse().map_err(|e| format!("{e}"))?;
    if pose.len() != 4 || pose.iter().any(|row| row.len() != 4) {
        let shape: Vec<usize> = pose.iter().map(Vec::len).collect();
        return Err(format!(
            "pose must be 4 rows of 4 numbers (row-major 4x4), got rows of lengths {shape:?}"
        ));
    }
    let pose: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| pose[i][j]));
    let &[sx, sy, sz] = size else {
        return Err(format!("size must be 3 numbers, got {}", size.len()));
    };
    let size = Vector3::new(sx, sy, sz);
    check_size(&size, strict_size).map_err(|e| e.to_string())?;
    let pose = pose_from_matrix4(&pose, size).map_err(|e| e.to_string())?;
    Ok((category, pose))
}

/// Parses a results file into frames, validating every object.
pub fn frames_from_json(text: &str) -> Result<Vec<FrameEval>, InputError> {
    let file: FileJson = serde_json::from_str(text)?;
    let mut frames = Vec::with_capacity(file.frames.len());
    for (index, mut value) in file.frames.into_iter().enumerate() {
        let name = frame_name(&value, index);
        let fail = |reason: String| InputError::Frame {
            frame: name.clone(),
            reason,
        };
        let id = match value.as_object_mut().and_then(|o| o.remove("id")) {
            Some(serde_json::Value::String(s)) => s,
            Some(serde_json::Value::Number(n)) => n.to_string(),
            None => index.to_string(),
            Some(other) => {
                return Err(fail(format!(
                    "id must be a string or a number, got {other}"
                )))
            }
        };
        let frame: FrameJson = serde_json::from_value(value).map_err(|e| fail(e.to_string()))?;
        let gt = frame
            .gt
            .into_iter()
            .enumerate()
            .map(|(i, value)| {
                let at = |r: String| fail(format!("gt[{i}]: {r}"));
                let g: GtJson = serde_json::from_value(value).map_err(|e| at(e.to_string()))?;
                let (category, pose) = object(&g.class, &g.pose, &g.size, true).map_err(at)?;
                Ok(GroundTruth {
                    category,
                    pose,
                    handle_visible: g.handle_visible,
                })
            })
            .collect::<Result<Vec<_>, InputError>>()?;
        let pred = frame
            .pred
            .into_iter()
            .enumerate()
            .map(|(i, value)| {
                let at = |r: String| fail(format!("pred[{i}]: {r}"));
                let p: PredJson = serde_json::from_value(value).map_err(|e| at(e.to_string()))?;
                let (category, pose) = object(&p.class, &p.pose, &p.size, false).map_err(at)?;
                Ok(Prediction {
                    category,
                    pose,
                    score: p.score,
                })
            })
            .collect::<Result<Vec<_>, InputError>>()?;
        frames.push(FrameEval { id, gt, pred });
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_within_tolerance_pass() {
        let r = *nalgebra::Rotation3::from_euler_angles(0.2, 0.3, 0.4).matrix();
        // Six printed decimals.
        let rounded = r.map(|v: f64| (v * 1e6).round() / 1e6);
        assert!(check_rotation(&rounded).is_ok());
        assert!(matches!(
            check_rotation(&(r * 1.01)),
            Err(PoseError::NotRotation { .. })
        ));
    }
}
