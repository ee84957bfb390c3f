//! `georef bench`: refinement latency per detection, for presets, iteration counts and
//! batch sizes, as medians over repeated runs of the full refiner (sampling included).

use anyhow::{ensure, Context, Result};
use candle_core::Device;
use georef::geometry::{Camera, Category, PoseEstimate};
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::refine::{Detection, GeoRefRefiner, PoseRefiner, RefineOptions};
use nalgebra::{Point3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::time::Instant;

/// A network width preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// The release's widths.
    Paper,
    /// The narrow fast preset.
    Compact,
}

/// Arguments of `georef bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Presets to time (repeatable); default: paper and compact.
    #[arg(long, value_enum)]
    pub preset: Vec<Preset>,
    /// Weights for the timed preset (one preset only); default: freshly initialised
    /// weights (timing does not depend on their values).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Refinement steps per call (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1,4")]
    pub iterations: Vec<usize>,
    /// Detections per call (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1,8")]
    pub batch: Vec<usize>,
    /// Timed calls per configuration (after one warm-up call).
    #[arg(long, default_value_t = 10)]
    pub samples: usize,
    /// The category priors directory.
    #[arg(long, default_value_os_t = Priors::shipped_dir())]
    pub priors: PathBuf,
}

/// Synthetic detections: each category's mean shape posed in front of the camera at a
/// metric size, with depth noise, and the initial estimate perturbed from that pose.
fn detections(priors: &Priors, count: usize, rng: &mut ChaCha8Rng) -> Vec<Detection> {
    (0..count)
        .map(|i| {
            let category = Category::ALL[i % Category::ALL.len()];
            let size = Vector3::new(0.12, 0.15, 0.11);
            let rotation = Rotation3::from_euler_angles(rng.random_range(-0.5..0.5), rng.random_range(-3.1..3.1), 0.2);
            let translation = Vector3::new(rng.random_range(-0.15..0.15), rng.random_range(-0.1..0.1), rng.random_range(0.6..0.9));
            let points = priors
                .get(category)
                .unwrap_or(&[])
                .iter()
                .cycle()
                .take(2000)
                .map(|p| {
                    let noise = Vector3::new(0.0, 0.0, rng.random_range(-0.003..0.003));
                    Point3::from(rotation * size.component_mul(&p.cast::<f64>()) + translation + noise).cast::<f32>()
                })
                .collect();
            let jitter = Rotation3::from_euler_angles(0.1, -0.15, 0.05);
            Detection {
                id: format!("bench-{i}"),
                class: category.name().to_string(),
                initial: PoseEstimate {
                    rotation: (jitter * rotation).into_inner(),
                    translation: translation + Vector3::new(0.01, -0.01, 0.02),
                    size: size * 1.1,
                },
                points,
            }
        })
        .collect()
}

/// A freshly initialised network whose steps stay valid.
///
/// The release's initialisation makes every head output nearly 0, and vz ≈ 0 would put
/// the object at depth 0 after one step, ending the refinement there. Biasing the
/// translation head to the identity step (vz ≈ 1) keeps every timed step running; the
/// arithmetic, and so the timing, does not depend on the values.
fn random_model(cfg: &Config, device: &Device) -> Result<GeoRef> {
    let varmap = candle_nn::VarMap::new();
    let mut model = GeoRef::from_varmap(cfg, &varmap, device)?;
    {
        let vars = varmap.data().lock().map_err(|_| anyhow::anyhow!("the VarMap lock is poisoned"))?;
        let bias = vars
            .get("ts_head.head_t.conv_p.bias")
            .context("the network has no ts_head.head_t.conv_p.bias")?;
        bias.set(&candle_core::Tensor::ones(1, candle_core::DType::F32, device)?)?;
    }
    model.sync_fast()?;
    Ok(model)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Runs `georef bench`.
pub fn run(args: Args) -> Result<()> {
    let presets = if args.preset.is_empty() { vec![Preset::Paper, Preset::Compact] } else { args.preset.clone() };
    ensure!(args.weights.is_none() || presets.len() == 1, "--weights applies to one --preset only");
    ensure!(args.samples > 0, "--samples must be at least 1");
    ensure!(args.batch.iter().all(|&b| b > 0), "--batch sizes must be at least 1");
    let priors = Priors::load_dir(&args.priors).context("loading the category priors")?;
    let device = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(0);

    println!(
        "{:<8} {:>5} {:>5} {:>14} {:>14} {:>14}  (ms per detection, {} samples)",
        "preset", "iters", "batch", "median", "min", "max", args.samples
    );
    for preset in presets {
        let cfg = match preset {
            Preset::Paper => Config::paper(),
            Preset::Compact => Config::compact(),
        };
        let model = match &args.weights {
            Some(w) => {
                // A config shipped beside the weights wins over the preset's widths.
                let beside = Config::path_beside(w);
                let cfg = if beside.exists() { Config::load(&beside)? } else { cfg.clone() };
                GeoRef::load(&cfg, w, &device).with_context(|| format!("loading {}", w.display()))?
            }
            None => random_model(&cfg, &device).context("initialising a model")?,
        };
        let refiner = GeoRefRefiner::new(model, priors.clone(), device.clone());
        for &iterations in &args.iterations {
            for &batch in &args.batch {
                let dets = detections(&priors, batch, &mut rng);
                let options = RefineOptions { iterations, seed: 0 };
                let failed = refiner
                    .refine_batch(&Camera::REAL275, &dets, &options)
                    .iter()
                    .filter_map(|r| r.as_ref().err())
                    .map(|e| e.reason.clone())
                    .collect::<Vec<_>>();
                if !failed.is_empty() {
                    // Random weights may push an estimate out of range; the remaining
                    // steps then run on fewer detections, so say so next to the figure.
                    eprintln!("note: {} of {batch} detections failed ({})", failed.len(), failed[0]);
                }
                let per_detection_ms: Vec<f64> = (0..args.samples)
                    .map(|_| {
                        let start = Instant::now();
                        let out = refiner.refine_batch(&Camera::REAL275, &dets, &options);
                        std::hint::black_box(out);
                        start.elapsed().as_secs_f64() * 1e3 / batch as f64
                    })
                    .collect();
                let min = per_detection_ms.iter().copied().fold(f64::INFINITY, f64::min);
                let max = per_detection_ms.iter().copied().fold(0.0, f64::max);
                println!(
                    "{:<8} {:>5} {:>5} {:>14.2} {:>14.2} {:>14.2}",
                    format!("{preset:?}").to_lowercase(),
                    iterations,
                    batch,
                    median(per_detection_ms),
                    min,
                    max
                );
            }
        }
    }
    Ok(())
}
