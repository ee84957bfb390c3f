//! `georef bench`: refinement latency per detection, for presets, kernel modes, iteration counts and
//! batch sizes, as medians over repeated runs of the full refiner (sampling included).

use anyhow::{ensure, Context, Result};
use candle_core::Device;
use georef::geometry::{Camera, Category, PoseEstimate};
use georef::model::{Config, CpuMode, GeoRef};
use georef::priors::Priors;
use georef::refine::gains::StepGains;
use georef::refine::{Detection, GeoRefRefiner, PoseRefiner, RefineOptions};
use nalgebra::{Point3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::replay::load_network;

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
    /// Kernel instruction sets to time (comma-separated: avx512, avx2, portable, amx (bf16
    /// products), auto, or all = every one this CPU has); default: `GEOREF_CPU`, else the
    /// best f32 level this CPU has.
    #[arg(long, value_delimiter = ',')]
    pub cpu: Vec<String>,
    /// The category priors directory.
    #[arg(long, default_value_os_t = Priors::shipped_dir())]
    pub priors: PathBuf,
    /// Idle milliseconds before each timed call, as a node idles between frames (0:
    /// back to back).
    #[arg(long, default_value_t = 0.0)]
    pub gap_ms: f64,
}

/// Synthetic detections: each category's mean shape posed in front of the camera at a
/// metric size, with depth noise, and the initial estimate perturbed from that pose.
fn detections(priors: &Priors, count: usize, points: usize, rng: &mut ChaCha8Rng) -> Vec<Detection> {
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
                .take(points)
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

/// CPU time consumed so far by all threads of this process (ns), from Linux's
/// `/proc/self/task/*/schedstat`; `None` elsewhere. On a loaded machine wall time
/// includes waiting for a core; CPU time does not.
fn process_cpu_ns() -> Option<u64> {
    let tasks = std::fs::read_dir("/proc/self/task").ok()?;
    let mut total = 0u64;
    for task in tasks.flatten() {
        // A thread may exit between the listing and the read: skip it.
        let Ok(text) = std::fs::read_to_string(task.path().join("schedstat")) else { continue };
        total += text.split_whitespace().next().and_then(|v| v.parse::<u64>().ok())?;
    }
    Some(total)
}

/// The median of `v` (the mean of the middle two for an even count).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// The refiner alone, for `georef bench-node`'s baseline: the node's model, priors and
/// iteration count, timed per call.
pub(crate) struct ModelAlone {
    refiner: GeoRefRefiner,
    options: RefineOptions,
}

impl ModelAlone {
    /// Loads `model` (with its config and step gains beside it) and the shipped priors.
    pub(crate) fn load(model: &Path, iterations: usize) -> Result<ModelAlone> {
        let (net, gains) = load_network(model)?;
        let priors = Priors::load_dir(&Priors::shipped_dir()).context("loading the category priors")?;
        let refiner = GeoRefRefiner::new(net, priors, Device::Cpu).with_step_gains(gains);
        Ok(ModelAlone { refiner, options: RefineOptions { iterations, seed: 0, first_step: 1 } })
    }

    /// Milliseconds of one `refine_batch` of `dets`.
    pub(crate) fn time_ms(&self, dets: &[Detection]) -> f64 {
        let start = Instant::now();
        std::hint::black_box(self.refiner.refine_batch(&Camera::REAL275, dets, &self.options));
        start.elapsed().as_secs_f64() * 1e3
    }
}

/// Runs `georef bench`.
pub fn run(args: Args) -> Result<()> {
    let presets = if args.preset.is_empty() { vec![Preset::Paper, Preset::Compact] } else { args.preset.clone() };
    ensure!(args.weights.is_none() || presets.len() == 1, "--weights applies to one --preset only");
    ensure!(args.samples > 0, "--samples must be at least 1");
    ensure!(args.gap_ms.is_finite() && (0.0..=60_000.0).contains(&args.gap_ms), "--gap-ms must be between 0 and 60000");
    ensure!(args.batch.iter().all(|&b| b > 0), "--batch sizes must be at least 1");
    let modes = if args.cpu.is_empty() {
        vec![CpuMode::from_env()?]
    } else if args.cpu.iter().any(|m| m == "all") {
        let mut all = CpuMode::supported();
        all.extend([CpuMode::Amx].into_iter().filter(|m| m.is_supported()));
        all
    } else {
        args.cpu.iter().map(|m| CpuMode::parse_supported(m)).collect::<Result<Vec<_>, _>>().context("--cpu")?
    };
    let priors = Priors::load_dir(&args.priors).context("loading the category priors")?;
    let device = Device::Cpu;

    println!(
        "{:<8} {:<8} {:>5} {:>5} {:>12} {:>10} {:>10} {:>12}  (ms per detection, {} samples; cpu = all threads)",
        "preset", "kernels", "iters", "batch", "median", "min", "max", "cpu median", args.samples
    );
    for preset in presets {
        let cfg = match preset {
            Preset::Paper => Config::paper(),
            Preset::Compact => Config::compact(),
        };
        for &mode in &modes {
            let (mut model, gains) = match &args.weights {
                Some(w) => {
                    // A config shipped beside the weights wins over the preset's widths.
                    let beside = Config::path_beside(w);
                    let cfg = if beside.exists() { Config::load(&beside)? } else { cfg.clone() };
                    let gains = StepGains::load_beside(w).with_context(|| format!("the step gains of {}", w.display()))?;
                    (GeoRef::load(&cfg, w, &device).with_context(|| format!("loading {}", w.display()))?, gains)
                }
                None => (random_model(&cfg, &device).context("initialising a model")?, StepGains::paper()),
            };
            model.set_cpu_mode(mode)?;
            // Every kernel mode of a preset sees the same detections.
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            bench_model(&args, preset, model, gains, &priors, &mut rng)?;
        }
    }
    Ok(())
}

/// Times one network (preset, weights, kernels) over the iteration counts and batches.
fn bench_model(args: &Args, preset: Preset, model: GeoRef, gains: StepGains, priors: &Priors, rng: &mut ChaCha8Rng) -> Result<()> {
    let mode = model.cpu_mode();
    let device = Device::Cpu;
    let refiner = GeoRefRefiner::new(model, priors.clone(), device).with_step_gains(gains);
    for &iterations in &args.iterations {
        for &batch in &args.batch {
            let dets = detections(priors, batch, 2000, rng);
            let options = RefineOptions { iterations, seed: 0, first_step: 1 };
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
            let mut wall_ms = Vec::with_capacity(args.samples);
            let mut cpu_ms = Vec::with_capacity(args.samples);
            for _ in 0..args.samples {
                if args.gap_ms > 0.0 {
                    std::thread::sleep(std::time::Duration::from_secs_f64(args.gap_ms * 1e-3));
                }
                let cpu0 = process_cpu_ns();
                let start = Instant::now();
                let out = refiner.refine_batch(&Camera::REAL275, &dets, &options);
                std::hint::black_box(out);
                wall_ms.push(start.elapsed().as_secs_f64() * 1e3 / batch as f64);
                if let (Some(a), Some(b)) = (cpu0, process_cpu_ns()) {
                    cpu_ms.push(b.saturating_sub(a) as f64 * 1e-6 / batch as f64);
                }
            }
            let min = wall_ms.iter().copied().fold(f64::INFINITY, f64::min);
            let max = wall_ms.iter().copied().fold(0.0, f64::max);
            let cpu = if cpu_ms.len() == wall_ms.len() { format!("{:.2}", median(cpu_ms)) } else { "-".into() };
            println!(
                "{:<8} {:<8} {:>5} {:>5} {:>12.2} {:>10.2} {:>10.2} {:>12}",
                format!("{preset:?}").to_lowercase(),
                mode.name(),
                iterations,
                batch,
                median(wall_ms),
                min,
                max,
                cpu
            );
        }
    }
    Ok(())
}
