//! Reading checkpoints (safetensors, or a PyTorch `torch.save` zip) and checking them
//! against the names and shapes a [`Config`] expects, before any tensor data is read.

use super::config::Config;
use candle_core::{DType, Device, Tensor};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// How many offending keys an error lists.
const LISTED: usize = 5;

/// Why a checkpoint could not be used.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file could not be read.
    #[error("weights {path}: {source}")]
    Io {
        /// The weights file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is neither a readable safetensors file nor a PyTorch zip checkpoint.
    #[error("weights {path}: not a readable safetensors or PyTorch checkpoint: {reason}")]
    Format {
        /// The weights file.
        path: PathBuf,
        /// What the reader said.
        reason: String,
    },
    /// Parameters the config needs are absent.
    #[error("weights {path}: {count} missing tensor(s), first: {first:?}")]
    Missing {
        /// The weights file.
        path: PathBuf,
        /// How many are missing.
        count: usize,
        /// The first few missing names, in the network's order.
        first: Vec<String>,
    },
    /// Tensors the network does not own (other than the unused `*.norm.*`).
    #[error("weights {path}: {count} unexpected tensor(s), first: {first:?}")]
    Unexpected {
        /// The weights file.
        path: PathBuf,
        /// How many are unexpected.
        count: usize,
        /// The first few unexpected names, sorted.
        first: Vec<String>,
    },
    /// A tensor whose shape does not match the config.
    #[error("weights {path}: {count} tensor(s) with a wrong shape, first: {name} is {found:?}, the config expects {expected:?}")]
    Shape {
        /// The weights file.
        path: PathBuf,
        /// How many tensors have a wrong shape.
        count: usize,
        /// The first such tensor.
        name: String,
        /// The shape the config implies.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor of a non-float dtype.
    #[error("weights {path}: tensor {name} has dtype {dtype}, expected a float type")]
    DType {
        /// The weights file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// Its dtype as the file names it.
        dtype: String,
    },
    /// candle failed while converting tensor data.
    #[error("weights {path}: {source}")]
    Candle {
        /// The weights file.
        path: PathBuf,
        /// The underlying error.
        source: candle_core::Error,
    },
}

/// Whether a checkpoint key is one of the release's unused head norms (`*.norm.*`).
fn is_unused_norm(name: &str) -> bool {
    name.contains(".norm.")
}

/// Checks names and shapes found in a file against what `cfg` needs.
pub fn validate_shapes(
    cfg: &Config,
    found: &HashMap<String, Vec<usize>>,
    path: &Path,
) -> Result<(), WeightsError> {
    let expected = cfg.parameter_shapes();
    let missing: Vec<String> =
        expected.iter().filter(|(n, _)| !found.contains_key(n)).map(|(n, _)| n.clone()).collect();
    if !missing.is_empty() {
        return Err(WeightsError::Missing {
            path: path.into(),
            count: missing.len(),
            first: missing.into_iter().take(LISTED).collect(),
        });
    }
    let known: HashMap<&str, &Vec<usize>> =
        expected.iter().map(|(n, s)| (n.as_str(), s)).collect();
    let mut unexpected: Vec<String> = found
        .keys()
        .filter(|n| !known.contains_key(n.as_str()) && !is_unused_norm(n))
        .cloned()
        .collect();
    if !unexpected.is_empty() {
        unexpected.sort();
        return Err(WeightsError::Unexpected {
            path: path.into(),
            count: unexpected.len(),
            first: unexpected.into_iter().take(LISTED).collect(),
        });
    }
    let wrong: Vec<&(String, Vec<usize>)> =
        expected.iter().filter(|(n, s)| &found[n] != s).collect();
    if let Some((name, shape)) = wrong.first() {
        return Err(WeightsError::Shape {
            path: path.into(),
            count: wrong.len(),
            name: name.clone(),
            expected: shape.clone(),
            found: found[name].clone(),
        });
    }
    Ok(())
}

/// Reads a checkpoint, validates it against `cfg`, and returns the network's tensors as
/// f32 on `device` (the unused norms dropped).
pub fn load_checkpoint(
    cfg: &Config,
    path: &Path,
    device: &Device,
) -> Result<HashMap<String, Tensor>, WeightsError> {
    let mut magic = [0u8; 4];
    {
        use std::io::Read;
        let mut f = std::fs::File::open(path)
            .map_err(|source| WeightsError::Io { path: path.into(), source })?;
        // A file shorter than 4 bytes is left to the safetensors reader to reject.
        let _ = f.read(&mut magic);
    }
    let tensors = if &magic == b"PK\x03\x04" {
        load_pth(cfg, path)?
    } else {
        load_safetensors(cfg, path)?
    };
    tensors
        .into_iter()
        .filter(|(n, _)| !is_unused_norm(n))
        .map(|(n, t)| {
            let t = t
                .to_dtype(DType::F32)
                .and_then(|t| t.to_device(device))
                .map_err(|source| WeightsError::Candle { path: path.into(), source })?;
            Ok((n, t))
        })
        .collect()
}

fn check_float(path: &Path, name: &str, dtype: DType) -> Result<(), WeightsError> {
    match dtype {
        DType::F32 | DType::F64 | DType::F16 | DType::BF16 => Ok(()),
        other => Err(WeightsError::DType {
            path: path.into(),
            name: name.into(),
            dtype: format!("{other:?}"),
        }),
    }
}

fn load_safetensors(cfg: &Config, path: &Path) -> Result<Vec<(String, Tensor)>, WeightsError> {
    let bytes = std::fs::read(path).map_err(|source| WeightsError::Io { path: path.into(), source })?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| WeightsError::Format { path: path.into(), reason: e.to_string() })?;
    let found: HashMap<String, Vec<usize>> =
        st.tensors().into_iter().map(|(n, v)| (n, v.shape().to_vec())).collect();
    validate_shapes(cfg, &found, path)?;
    let mut out = Vec::with_capacity(found.len());
    for (name, view) in st.tensors() {
        if is_unused_norm(&name) {
            continue;
        }
        let tensor = candle_core::safetensors::Load::load(&view, &Device::Cpu)
            .map_err(|source| WeightsError::Candle { path: path.into(), source })?;
        check_float(path, &name, tensor.dtype())?;
        out.push((name, tensor));
    }
    Ok(out)
}

fn load_pth(cfg: &Config, path: &Path) -> Result<Vec<(String, Tensor)>, WeightsError> {
    let format = |e: candle_core::Error| WeightsError::Format { path: path.into(), reason: e.to_string() };
    // The release nests its state dict under "model"; a raw state dict has no such key.
    let pth = match candle_core::pickle::PthTensors::new(path, Some("model")) {
        Ok(p) => p,
        Err(e) if e.to_string().contains("key model not found") => {
            candle_core::pickle::PthTensors::new(path, None).map_err(format)?
        }
        Err(e) => return Err(format(e)),
    };
    let found: HashMap<String, Vec<usize>> = pth
        .tensor_infos()
        .iter()
        .map(|(n, info)| (n.clone(), info.layout.dims().to_vec()))
        .collect();
    if found.is_empty() {
        return Err(WeightsError::Format { path: path.into(), reason: "no tensors in the state dict".into() });
    }
    validate_shapes(cfg, &found, path)?;
    let names: BTreeMap<&String, ()> = found.keys().map(|n| (n, ())).collect();
    let mut out = Vec::with_capacity(names.len());
    for name in names.keys() {
        if is_unused_norm(name) {
            continue;
        }
        check_float(path, name, pth.tensor_infos()[*name].dtype)?;
        let tensor = pth
            .get(name)
            .map_err(format)?
            .ok_or_else(|| WeightsError::Format { path: path.into(), reason: format!("{name} vanished") })?;
        out.push(((*name).clone(), tensor));
    }
    Ok(out)
}
