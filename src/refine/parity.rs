//! Recorded reference runs (the shared `georef_parity` fixture format) and the
//! deviations of our refiner from them.
//!
//! `cases.safetensors` holds `input.observed`/`input.prior` (B, N, 3), `input.rotation`
//! (B, 3, 3), `input.translation`/`input.size` (B, 3), `input.camera_k` (B, 3, 3),
//! optionally `iter1.rot6d` (B, 6), `iter1.dt`/`iter1.ds` (B, 3) and the step-1 dense
//! features `iter1.feat_r`, `iter1.feat_ts`, `iter1.kps_feat_r`, `iter1.kps_feat_ts`
//! (B, C, K) of the first K points, and `iterN.rotation`/`translation`/`size` for
//! N = 1, 2, ….

use super::{HeadStep, SampledInput, SampledTrajectory};
use crate::geometry::PoseEstimate;
use crate::model::DenseFeatures;
use candle_core::{DType, Device, Tensor};
use nalgebra::{Matrix3, Vector3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Why a fixture could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FixtureError {
    /// The safetensors file could not be read.
    #[error("cannot read {path}: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A required tensor is absent.
    #[error("the fixture has no tensor {0}")]
    Missing(String),
    /// A tensor has the wrong shape.
    #[error("{key} has shape {got:?}; expected {want:?}")]
    Shape {
        /// The tensor's key.
        key: String,
        /// Its shape.
        got: Vec<usize>,
        /// The shape the fixture format requires.
        want: Vec<usize>,
    },
}

/// A fixture's inputs and recorded outputs.
#[derive(Debug, Clone)]
pub struct ParityFixture {
    /// One sampled input per case.
    pub inputs: Vec<SampledInput>,
    /// The heads' outputs of step 1, if recorded.
    pub first_heads: Option<Vec<HeadStep>>,
    /// `expected[i][c]`: case c's estimate after step i + 1.
    pub expected: Vec<Vec<PoseEstimate>>,
    /// The recorded step-1 dense features, those present of the four.
    pub features: Vec<RecordedFeature>,
}

/// One recorded dense feature map of step 1, for the first `points` points.
#[derive(Debug, Clone)]
pub struct RecordedFeature {
    /// `feat_r`, `feat_ts`, `kps_feat_r` or `kps_feat_ts`.
    pub name: &'static str,
    /// (B, C, K) as recorded.
    pub shape: [usize; 3],
    /// Row-major values.
    pub values: Vec<f32>,
}

/// The feature maps a fixture may record, by their key after `iter1.`.
pub const FEATURE_NAMES: [&str; 4] = ["feat_r", "feat_ts", "kps_feat_r", "kps_feat_ts"];

/// The largest absolute deviation of one quantity at one step, over all cases and entries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deviation {
    /// `rot6d`, `dt`, `ds` (step 1 only), `rotation`, `translation`, `size`.
    pub quantity: &'static str,
    /// The step (1-based).
    pub iteration: usize,
    /// max |ours − recorded|; NaN when either side is not finite. For features it is
    /// relative: per case divided by that case's largest recorded |feature|.
    pub max_abs: f64,
}

/// The fixture's weights file: `weights.safetensors`, else `weights.pth`.
pub fn default_weights(dir: &Path) -> Option<PathBuf> {
    ["weights.safetensors", "weights.pth"].iter().map(|f| dir.join(f)).find(|p| p.exists())
}

struct Tensors {
    map: HashMap<String, Tensor>,
}

impl Tensors {
    fn get(&self, key: &str, want: &[usize]) -> Result<Vec<f32>, FixtureError> {
        let t = self.map.get(key).ok_or_else(|| FixtureError::Missing(key.into()))?;
        if t.dims() != want {
            return Err(FixtureError::Shape { key: key.into(), got: t.dims().to_vec(), want: want.to_vec() });
        }
        let values = t.to_dtype(DType::F32).and_then(|t| t.flatten_all()).and_then(|t| t.to_vec1::<f32>());
        values.map_err(|e| FixtureError::Read { path: PathBuf::from(key), reason: e.to_string() })
    }

    fn poses(&self, prefix: &str, b: usize) -> Result<Vec<PoseEstimate>, FixtureError> {
        let r = self.get(&format!("{prefix}.rotation"), &[b, 3, 3])?;
        let t = self.get(&format!("{prefix}.translation"), &[b, 3])?;
        let s = self.get(&format!("{prefix}.size"), &[b, 3])?;
        Ok((0..b)
            .map(|i| PoseEstimate {
                rotation: Matrix3::from_row_slice(&r[9 * i..9 * i + 9]).cast(),
                translation: Vector3::from_column_slice(&t[3 * i..3 * i + 3]).cast(),
                size: Vector3::from_column_slice(&s[3 * i..3 * i + 3]).cast(),
            })
            .collect())
    }
}

impl ParityFixture {
    /// Reads `dir/cases.safetensors` for a network of `num_points` points per cloud.
    pub fn load(dir: &Path, num_points: usize) -> Result<ParityFixture, FixtureError> {
        let path = dir.join("cases.safetensors");
        let map = candle_core::safetensors::load(&path, &Device::Cpu)
            .map_err(|e| FixtureError::Read { path: path.clone(), reason: e.to_string() })?;
        let tensors = Tensors { map };
        let b = tensors
            .map
            .get("input.observed")
            .ok_or_else(|| FixtureError::Missing("input.observed".into()))?
            .dims()
            .first()
            .copied()
            .unwrap_or(0);
        let n = num_points;
        let observed = tensors.get("input.observed", &[b, n, 3])?;
        let prior = tensors.get("input.prior", &[b, n, 3])?;
        let k = tensors.get("input.camera_k", &[b, 3, 3])?;
        let initial = tensors.poses("input", b)?;
        let points = |v: &[f32], i: usize| -> Vec<Vector3<f32>> {
            v[i * n * 3..(i + 1) * n * 3].chunks_exact(3).map(Vector3::from_column_slice).collect()
        };
        let inputs = (0..b)
            .map(|i| SampledInput {
                id: format!("case {i}"),
                observed: points(&observed, i),
                prior: points(&prior, i),
                initial: initial[i],
                fx: f64::from(k[9 * i]),
                fy: f64::from(k[9 * i + 4]),
            })
            .collect();
        let first_heads = if tensors.map.contains_key("iter1.rot6d") {
            let r = tensors.get("iter1.rot6d", &[b, 6])?;
            let t = tensors.get("iter1.dt", &[b, 3])?;
            let s = tensors.get("iter1.ds", &[b, 3])?;
            Some(
                (0..b)
                    .map(|i| HeadStep {
                        rot6d: std::array::from_fn(|j| r[6 * i + j]),
                        dt: std::array::from_fn(|j| t[3 * i + j]),
                        ds: std::array::from_fn(|j| s[3 * i + j]),
                    })
                    .collect(),
            )
        } else {
            None
        };
        let mut expected = Vec::new();
        while tensors.map.contains_key(&format!("iter{}.rotation", expected.len() + 1)) {
            expected.push(tensors.poses(&format!("iter{}", expected.len() + 1), b)?);
        }
        if expected.is_empty() {
            return Err(FixtureError::Missing("iter1.rotation".into()));
        }
        let mut features = Vec::new();
        for name in FEATURE_NAMES {
            let key = format!("iter1.{name}");
            let Some(t) = tensors.map.get(&key) else { continue };
            let shape = match *t.dims() {
                [tb, c, k] if tb == b && k <= n => [tb, c, k],
                _ => {
                    return Err(FixtureError::Shape { key, got: t.dims().to_vec(), want: vec![b, 0, n] });
                }
            };
            let values = tensors.get(&key, &shape)?;
            features.push(RecordedFeature { name, shape, values });
        }
        Ok(ParityFixture { inputs, first_heads, expected, features })
    }

    /// How many steps the fixture records.
    pub fn iterations(&self) -> usize {
        self.expected.len()
    }

    /// Our deviations from the recording, given one trajectory per case (each with at
    /// least [`Self::iterations`] steps).
    pub fn deviations(&self, results: &[SampledTrajectory]) -> Vec<Deviation> {
        let mut out = Vec::new();
        if let Some(heads) = &self.first_heads {
            let ours: Vec<Option<&HeadStep>> = results.iter().map(|r| r.heads.first()).collect();
            type Pick = fn(&HeadStep) -> &[f32];
            let quantities: [(&'static str, Pick); 3] =
                [("rot6d", |h| &h.rot6d), ("dt", |h| &h.dt), ("ds", |h| &h.ds)];
            for (quantity, pick) in quantities {
                let max_abs = heads
                    .iter()
                    .zip(&ours)
                    .map(|(want, got)| match got {
                        Some(got) => max_abs_diff(pick(got).iter().zip(pick(want)).map(|(a, b)| (f64::from(*a), f64::from(*b)))),
                        None => f64::NAN,
                    })
                    .fold(0.0, worse);
                out.push(Deviation { quantity, iteration: 1, max_abs });
            }
        }
        for (i, want) in self.expected.iter().enumerate() {
            let step = i + 1;
            let per_case = |f: &dyn Fn(&PoseEstimate, &PoseEstimate) -> f64| {
                want.iter()
                    .zip(results)
                    .map(|(w, r)| r.poses.get(step).map_or(f64::NAN, |g| f(g, w)))
                    .fold(0.0, worse)
            };
            let pairs = |a: &[f64], b: &[f64]| max_abs_diff(a.iter().copied().zip(b.iter().copied()));
            out.push(Deviation {
                quantity: "rotation",
                iteration: step,
                max_abs: per_case(&|g, w| pairs(g.rotation.as_slice(), w.rotation.as_slice())),
            });
            out.push(Deviation {
                quantity: "translation",
                iteration: step,
                max_abs: per_case(&|g, w| pairs(g.translation.as_slice(), w.translation.as_slice())),
            });
            out.push(Deviation {
                quantity: "size",
                iteration: step,
                max_abs: per_case(&|g, w| pairs(g.size.as_slice(), w.size.as_slice())),
            });
        }
        out
    }

    /// The relative deviation of our step-1 dense features (layout (B, C, N)) from the
    /// recorded ones: per case, max |ours − recorded| over the recorded points and
    /// channels divided by the case's largest recorded |feature|; the worst case.
    pub fn feature_deviations(&self, ours: &DenseFeatures) -> Result<Vec<Deviation>, FixtureError> {
        let mut out = Vec::new();
        for rec in &self.features {
            let t = match rec.name {
                "feat_r" => &ours.feat_r,
                "feat_ts" => &ours.feat_ts,
                "kps_feat_r" => &ours.kps_feat_r,
                _ => &ours.kps_feat_ts,
            };
            let [b, c, k] = rec.shape;
            let read = |e: candle_core::Error| FixtureError::Read { path: PathBuf::from(rec.name), reason: e.to_string() };
            let dims = t.dims();
            if dims.len() != 3 || dims[0] != b || dims[1] != c || dims[2] < k {
                return Err(FixtureError::Shape { key: rec.name.into(), got: dims.to_vec(), want: vec![b, c, k] });
            }
            let got = t
                .narrow(2, 0, k)
                .and_then(|t| t.to_dtype(DType::F32))
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(read)?;
            let per_case = c * k;
            let max_abs = (0..b)
                .map(|i| {
                    let (g, w) = (&got[i * per_case..(i + 1) * per_case], &rec.values[i * per_case..(i + 1) * per_case]);
                    let scale = w.iter().map(|v| f64::from(v.abs())).fold(0.0, worse);
                    max_abs_diff(g.iter().zip(w).map(|(a, b)| (f64::from(*a), f64::from(*b)))) / scale
                })
                .fold(0.0, worse);
            out.push(Deviation { quantity: rec.name, iteration: 1, max_abs });
        }
        Ok(out)
    }
}

fn max_abs_diff(pairs: impl Iterator<Item = (f64, f64)>) -> f64 {
    pairs.map(|(a, b)| (a - b).abs()).fold(0.0, worse)
}

/// The larger deviation, where NaN (a broken output or recording) counts as the worst.
fn worse(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}
