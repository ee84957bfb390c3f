//! Checkpoints: the weights (safetensors, in the release's parameter names), the
//! model config (JSON), the optimiser state and the run state, written atomically
//! into one directory so that `--resume` continues the same run.

use super::optim::AdamW;
use super::trainer::{EvalReport, TrainConfig};
use candle_nn::VarMap;
use std::path::{Path, PathBuf};

/// The weights file of a checkpoint directory.
pub const WEIGHTS: &str = "model.safetensors";
/// The model config file (`<weights stem>.json`, where `georef replay --model` looks).
pub const MODEL_CONFIG: &str = "model.json";
/// The optimiser state file.
pub const OPTIMIZER: &str = "optimizer.safetensors";
/// The run state file.
pub const STATE: &str = "state.json";

/// What a resumed run needs besides weights and optimiser moments.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunState {
    /// Iterations completed.
    pub iteration: u64,
    /// The run's configuration (a resumed run must use the same).
    pub train: TrainConfig,
    /// The best held-out score so far, and the iteration it was reached at.
    pub best_score: f64,
    /// See `best_score`.
    pub best_iteration: u64,
    /// The last evaluation.
    pub last_eval: Option<EvalReport>,
    /// Training wall time so far (seconds, summed over resumed runs).
    pub wall_s: f64,
}

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// File system trouble.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A tensor file could not be written or read, or does not fit the model.
    #[error("{path}: {source}")]
    Tensor {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: candle_core::Error,
    },
    /// A JSON file could not be parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io { path: path.to_path_buf(), source }
}

fn tensor(path: &Path) -> impl FnOnce(candle_core::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Tensor { path: path.to_path_buf(), source }
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|source| CheckpointError::Json { path: path.to_path_buf(), source })?;
    std::fs::write(path, text + "\n").map_err(io(path))
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|source| CheckpointError::Json { path: path.to_path_buf(), source })
}

/// Writes a checkpoint into `dir` (replacing it): the files are written to a
/// sibling temporary directory first and renamed into place, so a crash never
/// leaves a half-written checkpoint. `optimizer` is omitted for a weights-only
/// (shipping) checkpoint.
pub fn save<C: serde::Serialize>(
    dir: &Path,
    varmap: &VarMap,
    model_config: &C,
    optimizer: Option<&AdamW>,
    state: &RunState,
) -> Result<(), CheckpointError> {
    let tmp = dir.with_extension("tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let w = tmp.join(WEIGHTS);
    varmap.save(&w).map_err(tensor(&w))?;
    write_json(&tmp.join(MODEL_CONFIG), model_config)?;
    if let Some(opt) = optimizer {
        let o = tmp.join(OPTIMIZER);
        opt.save(&o).map_err(tensor(&o))?;
    }
    write_json(&tmp.join(STATE), state)?;
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(io(dir))?;
    }
    std::fs::rename(&tmp, dir).map_err(io(dir))
}

/// Loads a checkpoint's weights into `varmap` (whose variables the model already
/// created) and, if given, the optimiser state; returns the run state.
pub fn load(dir: &Path, varmap: &mut VarMap, optimizer: Option<&mut AdamW>) -> Result<RunState, CheckpointError> {
    let w = dir.join(WEIGHTS);
    varmap.load(&w).map_err(tensor(&w))?;
    if let Some(opt) = optimizer {
        let o = dir.join(OPTIMIZER);
        opt.load(&o).map_err(tensor(&o))?;
    }
    read_json(&dir.join(STATE))
}
