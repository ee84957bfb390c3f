//! `georef check-parity DIR`: runs the refiner on a recorded fixture (the shared
//! `georef_parity` format) and reports, per quantity and iteration, the largest
//! deviation from the recorded outputs; fails beyond tolerance.

use anyhow::{bail, ensure, Context, Result};
use candle_core::{Device, Tensor};
use georef::geometry::PoseEstimate;
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::refine::{GeoRefRefiner, SampledInput, SampledTrajectory};
use nalgebra::{Matrix3, Vector3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Arguments of `georef check-parity`.
#[derive(clap::Args)]
pub struct Args {
    /// Fixture directory: `cases.safetensors` plus `weights.safetensors` or `weights.pth`.
    pub dir: PathBuf,
    /// Weights to load instead of the fixture's own (safetensors or a PyTorch checkpoint).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Model config JSON; default: the `paper` preset (the release's widths).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Largest deviation allowed on rotation-matrix entries and on rot6d.
    #[arg(long, default_value_t = 1e-4)]
    pub tolerance_rotation: f64,
    /// Largest deviation allowed on the translation head output dt (vx, vy in pixels, vz a ratio).
    #[arg(long, default_value_t = 1e-4)]
    pub tolerance_dt: f64,
    /// Largest deviation allowed on translations (metres).
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance_translation: f64,
    /// Largest deviation allowed on sizes and on the size head output ds (metres).
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance_size: f64,
}

/// The recorded inputs of a fixture: one sampled input per case.
struct Cases {
    tensors: HashMap<String, Tensor>,
    batch: usize,
}

impl Cases {
    fn load(path: &Path) -> Result<Cases> {
        let tensors = candle_core::safetensors::load(path, &Device::Cpu)
            .with_context(|| format!("reading the fixture cases {}", path.display()))?;
        let observed = tensors.get("input.observed").context("the fixture has no input.observed")?;
        let batch = observed.dims().first().copied().unwrap_or(0);
        ensure!(batch > 0, "input.observed has shape {:?}; expected (B, N, 3) with B > 0", observed.dims());
        Ok(Cases { tensors, batch })
    }

    /// The tensor `key` as f32 values, checked to have `shape` (B first).
    fn get(&self, key: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let t = self.tensors.get(key).with_context(|| format!("the fixture has no {key}"))?;
        ensure!(t.dims() == shape, "{key} has shape {:?}; expected {shape:?}", t.dims());
        Ok(t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
    }

    fn has(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// The fixture's per-case poses under `prefix` (`input`, `iter1`, …).
    fn poses(&self, prefix: &str) -> Result<Vec<PoseEstimate>> {
        let b = self.batch;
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

/// One line of the report.
struct Row {
    quantity: &'static str,
    iteration: usize,
    deviation: f64,
    tolerance: f64,
}

/// The larger deviation, where NaN (a broken output) counts as the worst.
fn worse(a: f64, b: f64) -> f64 {
    if b.is_nan() || b > a {
        b
    } else {
        a
    }
}

/// Runs `georef check-parity`.
pub fn run(args: Args) -> Result<()> {
    let cfg = match &args.config {
        Some(p) => serde_json::from_str::<Config>(
            &std::fs::read_to_string(p).with_context(|| format!("reading the model config {}", p.display()))?,
        )
        .with_context(|| format!("parsing the model config {}", p.display()))?,
        None => Config::paper(),
    };
    let weights = match &args.weights {
        Some(w) => w.clone(),
        None => ["weights.safetensors", "weights.pth"]
            .iter()
            .map(|f| args.dir.join(f))
            .find(|p| p.exists())
            .with_context(|| format!("{} has neither weights.safetensors nor weights.pth", args.dir.display()))?,
    };
    let cases = Cases::load(&args.dir.join("cases.safetensors"))?;
    let (b, n) = (cases.batch, cfg.num_points());

    let observed = cases.get("input.observed", &[b, n, 3])?;
    let prior = cases.get("input.prior", &[b, n, 3])?;
    let camera_k = cases.get("input.camera_k", &[b, 3, 3])?;
    let initial = cases.poses("input")?;
    let iterations = (1..).take_while(|i| cases.has(&format!("iter{i}.rotation"))).count();
    ensure!(iterations > 0, "the fixture records no iterN.rotation");

    let points = |v: &[f32], i: usize| -> Vec<Vector3<f32>> {
        v[i * n * 3..(i + 1) * n * 3].chunks_exact(3).map(Vector3::from_column_slice).collect()
    };
    let inputs: Vec<SampledInput> = (0..b)
        .map(|i| SampledInput {
            id: format!("case {i}"),
            observed: points(&observed, i),
            prior: points(&prior, i),
            initial: initial[i],
            fx: f64::from(camera_k[9 * i]),
            fy: f64::from(camera_k[9 * i + 4]),
        })
        .collect();

    let device = Device::Cpu;
    let model = GeoRef::load(&cfg, &weights, &device).with_context(|| format!("loading weights {}", weights.display()))?;
    let refiner = GeoRefRefiner::new(model, Priors::empty(), device);
    let results: Vec<SampledTrajectory> = refiner
        .refine_sampled(&inputs, iterations)
        .into_iter()
        .collect::<std::result::Result<_, _>>()
        .context("a fixture case could not be refined")?;

    let mut rows = Vec::new();
    for (quantity, key, width, tolerance) in [
        ("rot6d", "iter1.rot6d", 6, args.tolerance_rotation),
        ("dt", "iter1.dt", 3, args.tolerance_dt),
        ("ds", "iter1.ds", 3, args.tolerance_size),
    ] {
        if !cases.has(key) {
            continue;
        }
        let want = cases.get(key, &[b, width])?;
        let got = |r: &SampledTrajectory| -> Vec<f32> {
            let h = r.heads[0];
            match quantity {
                "rot6d" => h.rot6d.to_vec(),
                "dt" => h.dt.to_vec(),
                _ => h.ds.to_vec(),
            }
        };
        let deviation = results
            .iter()
            .enumerate()
            .flat_map(|(i, r)| got(r).into_iter().zip(want[i * width..(i + 1) * width].to_vec()))
            .map(|(g, w)| f64::from((g - w).abs()))
            .fold(0.0, worse);
        rows.push(Row { quantity, iteration: 1, deviation, tolerance });
    }
    for it in 1..=iterations {
        let want = cases.poses(&format!("iter{it}"))?;
        let worst = |f: &dyn Fn(&PoseEstimate, &PoseEstimate) -> f64| {
            results.iter().zip(&want).map(|(r, w)| f(&r.poses[it], w)).fold(0.0, worse)
        };
        rows.push(Row {
            quantity: "rotation",
            iteration: it,
            deviation: worst(&|g, w| (g.rotation - w.rotation).iter().map(|d| d.abs()).fold(0.0, worse)),
            tolerance: args.tolerance_rotation,
        });
        rows.push(Row {
            quantity: "translation",
            iteration: it,
            deviation: worst(&|g, w| (g.translation - w.translation).iter().map(|d| d.abs()).fold(0.0, worse)),
            tolerance: args.tolerance_translation,
        });
        rows.push(Row {
            quantity: "size",
            iteration: it,
            deviation: worst(&|g, w| (g.size - w.size).iter().map(|d| d.abs()).fold(0.0, worse)),
            tolerance: args.tolerance_size,
        });
    }

    println!("{} cases, {n} points, {iterations} iterations, weights {}", b, weights.display());
    println!("{:<12} {:>4} {:>12} {:>10}  result", "quantity", "iter", "max |dev|", "tolerance");
    let mut failed = Vec::new();
    for r in &rows {
        let ok = r.deviation <= r.tolerance;
        println!(
            "{:<12} {:>4} {:>12.3e} {:>10.1e}  {}",
            r.quantity,
            r.iteration,
            r.deviation,
            r.tolerance,
            if ok { "ok" } else { "FAIL" }
        );
        if !ok {
            failed.push(format!("{} at iteration {}", r.quantity, r.iteration));
        }
    }
    if !failed.is_empty() {
        bail!("beyond tolerance: {}", failed.join(", "));
    }
    println!("parity ok");
    Ok(())
}
