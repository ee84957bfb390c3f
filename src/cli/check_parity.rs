//! `georef check-parity DIR`: runs the refiner on a recorded fixture (the shared
//! `georef_parity` format) and reports, per quantity and iteration, the largest
//! deviation from the recorded outputs; fails beyond tolerance.

use anyhow::{bail, Context, Result};
use candle_core::Device;
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::refine::parity::{default_weights, ParityFixture};
use georef::refine::{GeoRefRefiner, SampledTrajectory};
use std::path::PathBuf;

/// Arguments of `georef check-parity`.
#[derive(clap::Args)]
pub struct Args {
    /// Fixture directory: `cases.safetensors` plus `weights.safetensors` or `weights.pth`.
    pub dir: PathBuf,
    /// Weights to load instead of the fixture's own (safetensors or a PyTorch checkpoint).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Model config JSON; default: `<weights stem>.json` beside the weights, else the
    /// `paper` preset (the release's widths).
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
    /// Largest deviation allowed on the step-1 dense features, relative to each case's
    /// largest recorded |feature| (near-tied kNN neighbours move a few points' features).
    #[arg(long, default_value_t = 2e-2)]
    pub tolerance_feature: f64,
}

/// Runs `georef check-parity`.
pub fn run(args: Args) -> Result<()> {
    let weights = match &args.weights {
        Some(w) => w.clone(),
        None => default_weights(&args.dir)
            .with_context(|| format!("{} has neither weights.safetensors nor weights.pth", args.dir.display()))?,
    };
    let cfg = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::load_beside(&weights)?,
    };
    let fixture = ParityFixture::load(&args.dir, cfg.num_points())
        .with_context(|| format!("reading the fixture in {}", args.dir.display()))?;

    let device = Device::Cpu;
    let model = GeoRef::load(&cfg, &weights, &device).with_context(|| format!("loading weights {}", weights.display()))?;
    let refiner = GeoRefRefiner::new(model, Priors::empty(), device);
    let results: Vec<SampledTrajectory> = refiner
        .refine_sampled(&fixture.inputs, fixture.iterations())
        .into_iter()
        .collect::<std::result::Result<_, _>>()
        .context("a fixture case could not be refined")?;
    let mut deviations = Vec::new();
    if !fixture.features.is_empty() {
        let (_, features) = refiner.first_step_features(&fixture.inputs).context("computing the step-1 features")?;
        deviations.extend(fixture.feature_deviations(&features)?);
    }
    deviations.extend(fixture.deviations(&results));

    println!(
        "{} cases, {} points, {} iterations, weights {}",
        fixture.inputs.len(),
        cfg.num_points(),
        fixture.iterations(),
        weights.display()
    );
    println!("{:<12} {:>4} {:>12} {:>10}  result", "quantity", "iter", "max |dev|", "tolerance");
    println!("(features: relative to each case's largest recorded |feature|)");
    let mut failed = Vec::new();
    for d in deviations {
        let tolerance = match d.quantity {
            "rotation" | "rot6d" => args.tolerance_rotation,
            "dt" => args.tolerance_dt,
            "translation" => args.tolerance_translation,
            "size" | "ds" => args.tolerance_size,
            _ => args.tolerance_feature,
        };
        // A NaN deviation fails: it is not <= anything.
        let ok = d.max_abs <= tolerance;
        println!(
            "{:<12} {:>4} {:>12.3e} {:>10.1e}  {}",
            d.quantity,
            d.iteration,
            d.max_abs,
            tolerance,
            if ok { "ok" } else { "FAIL" }
        );
        if !ok {
            failed.push(format!("{} at iteration {}", d.quantity, d.iteration));
        }
    }
    if !failed.is_empty() {
        bail!("beyond tolerance: {}", failed.join(", "));
    }
    println!("parity ok");
    Ok(())
}
