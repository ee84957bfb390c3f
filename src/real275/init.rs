//! CATRE's initial-pose file: per frame, the detector's estimates with their masks.

use serde::Deserialize;

use super::rle::CocoRle;

/// One initial estimate, as CATRE's `init_pose_*.json` stores it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct InitDetection {
    /// NOCS class id, 1..6.
    pub obj_id: i64,
    /// `[R | t]`, 3x4 row-major, metres.
    pub pose_est: [[f64; 4]; 3],
    /// Metric box size.
    pub scale_est: [f64; 3],
    /// The detector's confidence.
    pub score: f64,
    /// The detector's instance mask.
    pub segmentation: CocoRle,
}

/// Why the initial-pose file or one of its frames could not be read.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The reason.
        source: std::io::Error,
    },
    /// The file is not a JSON object keyed by frame.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: String,
        /// The parser's reason.
        source: serde_json::Error,
    },
    /// One frame's entry is not a list of detections.
    #[error("initial-pose entry {key}: {source}")]
    Entry {
        /// The frame key, `scene_N/XXXX`.
        key: String,
        /// The parser's reason.
        source: serde_json::Error,
    },
}

/// The initial-pose file, kept as parsed JSON so that each frame's entry is
/// deserialized (and its failure reported) on its own, when the frame is converted.
pub struct InitPoses {
    frames: std::collections::HashMap<String, serde_json::Value>,
}

impl InitPoses {
    /// Reads the whole file (tens of MB for the full test split).
    pub fn read(path: &std::path::Path) -> Result<InitPoses, InitError> {
        let p = path.display().to_string();
        let text = std::fs::read(path).map_err(|source| InitError::Io { path: p.clone(), source })?;
        let frames = serde_json::from_slice(&text).map_err(|source| InitError::Json { path: p, source })?;
        Ok(InitPoses { frames })
    }

    /// Takes a frame's detections out of the file (each frame is converted once, so
    /// its JSON is freed as the conversion proceeds); `None` when the file has no
    /// entry for the frame.
    pub fn take(&mut self, key: &str) -> Option<Result<Vec<InitDetection>, InitError>> {
        let v = self.frames.remove(key)?;
        Some(serde_json::from_value(v).map_err(|source| InitError::Entry { key: key.to_string(), source }))
    }

    /// Whether the file has an entry for the frame.
    pub fn contains(&self, key: &str) -> bool {
        self.frames.contains_key(key)
    }
}
