//! `georef train`: trains GeoReF on synthetic views of the 18 REAL275 train instances.

use anyhow::{bail, Context};
use candle_core::Device;
use candle_nn::VarMap;
use georef::geometry::Camera;
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::synth::{ModelLibrary, SceneConfig, SceneGenerator, Split};
use georef::train::checkpoint::{self, RunState};
use georef::geometry::Category;
use georef::train::data::{held_out_objects, sensor_variants, CategoryWeighted, Mixture, SceneSource};
use georef::train::init::initialize;
use georef::train::noise::{Augment, InitNoise};
use georef::train::optim::{AdamW, AdamWConfig, Schedule};
use georef::train::run::{last_dir, run as run_training, RunOptions};
use georef::train::trainer::{apply_lr_gains, HeldOut, Inference, OutputGains, StepSampling, TrainConfig};
use std::io::IsTerminal;
use std::path::PathBuf;

/// Arguments of this subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// Run directory: `log.jsonl`, `last/` (resumable), `best/` (best held-out loss),
    /// `checkpoints/` (with `--keep-checkpoints`).
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in `--out` from `last/` (its saved training settings win).
    #[arg(long)]
    resume: bool,
    /// Network widths: `compact` or `paper`.
    #[arg(long, default_value = "compact")]
    preset: String,
    /// A model config JSON instead of a preset.
    #[arg(long)]
    model_config: Option<PathBuf>,
    /// Seed of data, noise, augmentation and initial weights.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Samples per batch.
    #[arg(long, default_value_t = 12)]
    batch: usize,
    /// Iterations of the whole schedule.
    #[arg(long, default_value_t = 20000)]
    iterations: u64,
    /// On `--resume`: change the run's length (and the end of its schedule) to this many
    /// iterations, e.g. to fit the time left once the speed is known.
    #[arg(long, requires = "resume")]
    extend_to: Option<u64>,
    /// Clip the gradient to this global L2 norm (0: no clipping).
    #[arg(long, default_value_t = 1.0)]
    clip_grad: f64,
    /// Learning-rate factor of the translation head's (vx, vy) outputs, in pixels:
    /// without it they need thousands of iterations to reach their range.
    #[arg(long, default_value_t = 50.0)]
    lr_gain_xy: f64,
    /// Learning-rate factor of the translation head's depth-ratio output `vz`.
    #[arg(long, default_value_t = 0.2)]
    lr_gain_z: f64,
    /// Learning-rate factor of the size head's outputs (metres).
    #[arg(long, default_value_t = 0.2)]
    lr_gain_size: f64,
    /// Learning-rate factor of the rotation heads' rot6d outputs.
    #[arg(long, default_value_t = 1.0)]
    lr_gain_rot: f64,
    /// Start a new run from the weights of a checkpoint directory (`best/` or `last/`
    /// of another run), with a fresh optimiser and schedule: fine-tuning.
    #[arg(long, conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// Flat learning rate (AdamW).
    #[arg(long, default_value_t = 5e-4)]
    lr: f64,
    /// Linear learning-rate warm-up (iterations).
    #[arg(long, default_value_t = 200)]
    warmup: u64,
    /// Start of the cosine anneal, as a fraction of the run.
    #[arg(long, default_value_t = 0.72)]
    anneal_start: f64,
    /// Refinement steps per sample once warmed up.
    #[arg(long, default_value_t = 4)]
    steps: usize,
    /// Iterations over which the step count grows from 1 to `--steps`.
    #[arg(long, default_value_t = 500)]
    step_warmup: u64,
    /// Back-propagate every unrolled step (`all`, the release) or a random step and
    /// all after it (`tail`: 2.5 of 4 steps on average).
    #[arg(long, value_enum, default_value = "all")]
    step_sampling: StepSampling,
    /// Initial-pose noise: `widened` (covers SPD-like errors), `release`, or `rotation`
    /// (the release's rotation noise, exact translation and size).
    #[arg(long, default_value = "widened")]
    noise: String,
    /// Frames in the training pool (train split; each rendered once, then cached).
    #[arg(long, default_value_t = 3000)]
    pool_frames: u64,
    /// Mix the default sensor and mask model with three others (`train::data::
    /// sensor_variants`: noisier, cleaner, leaky masks), each with its own frame pool.
    #[arg(long)]
    sensor_variants: bool,
    /// Draw a category this many times as often (`camera=2`; repeatable; unnamed: 1).
    #[arg(long, value_parser = parse_category_weight)]
    category_weight: Vec<(Category, f64)>,
    /// Points kept per object cloud.
    #[arg(long, default_value_t = 1200)]
    max_points: usize,
    /// Frames of the held-out set (train instances, other seed, SPD-like initial poses).
    #[arg(long, default_value_t = 12)]
    held_out_frames: u64,
    /// Checkpoint and evaluate at least this often (minutes of wall time)…
    #[arg(long, default_value_t = 5.0)]
    checkpoint_minutes: f64,
    /// …or every this many iterations, whichever comes first (0: by time only).
    #[arg(long, default_value_t = 0)]
    checkpoint_every: u64,
    /// Keep the weights of every checkpoint in `OUT/checkpoints/<iteration>/` (to pick
    /// the model to ship on a validation bag afterwards).
    #[arg(long)]
    keep_checkpoints: bool,
    /// Stop after this many minutes (with a checkpoint); resume later with `--resume`.
    #[arg(long)]
    max_minutes: Option<f64>,
    /// Training log record every this many iterations.
    #[arg(long, default_value_t = 10)]
    log_every: u64,
    /// The REAL275 object models (`instances.json` and PLYs).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Category priors directory.
    #[arg(long)]
    priors: Option<PathBuf>,
}

fn parse_category_weight(s: &str) -> Result<(Category, f64), String> {
    let (c, w) = s.split_once('=').ok_or_else(|| format!("{s:?}: expected CATEGORY=WEIGHT"))?;
    let c: Category = c.parse().map_err(|e| format!("{e}"))?;
    let w: f64 = w.parse().map_err(|e| format!("{w:?}: {e}"))?;
    Ok((c, w))
}

/// The held-out set's seed offset from the run seed: far from any training frame.
const HELD_OUT_SEED: u64 = 0x4_e1d0;

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let device = Device::Cpu;
    let model_cfg = match (&args.model_config, args.preset.as_str()) {
        (Some(p), _) => Config::load(p).with_context(|| format!("reading {}", p.display()))?,
        (None, "compact") => Config::compact(),
        (None, "paper") => Config::paper(),
        (None, other) => bail!("unknown preset {other:?} (expected compact or paper)"),
    };
    let noise = match args.noise.as_str() {
        "widened" => InitNoise::widened(),
        "release" => InitNoise::release(),
        "rotation" => InitNoise::rotation_only(),
        other => bail!("unknown noise {other:?} (expected widened, release or rotation)"),
    };
    if args.batch == 0 || args.iterations == 0 || args.steps == 0 {
        bail!("--batch, --iterations and --steps must be positive");
    }
    let lr_ok = args.lr.is_finite() && args.lr > 0.0;
    if !lr_ok || !(0.0..=1.0).contains(&args.anneal_start) {
        bail!("--lr must be positive and --anneal-start in [0, 1]");
    }
    let camera = Camera::REAL275;
    let fresh = TrainConfig {
        seed: args.seed,
        batch: args.batch,
        iterations: args.iterations,
        steps: args.steps,
        step_warmup: args.step_warmup,
        step_sampling: args.step_sampling,
        schedule: Schedule {
            base: args.lr,
            warmup: args.warmup,
            total: args.iterations,
            anneal_start: args.anneal_start,
            final_factor: 0.01,
        },
        noise,
        augment: Augment::default(),
        fx: camera.fx,
        fy: camera.fy,
        clip_grad: (args.clip_grad > 0.0).then_some(args.clip_grad),
        output_gains: OutputGains { xy: args.lr_gain_xy, z: args.lr_gain_z, size: args.lr_gain_size, rot: args.lr_gain_rot },
    };
    let models_dir = args.models.clone().unwrap_or_else(ModelLibrary::default_dir);
    let library = ModelLibrary::load(&models_dir).with_context(|| format!("loading models from {}", models_dir.display()))?;
    let priors_dir = args.priors.clone().unwrap_or_else(Priors::shipped_dir);
    let priors = Priors::load_dir(&priors_dir)?;

    let mut varmap = VarMap::new();
    let net = GeoRef::from_varmap(&model_cfg, &varmap, &device)?;
    let mut opt = AdamW::new(varmap.data().lock().map_err(|_| anyhow::anyhow!("poisoned var map"))?.clone(), AdamWConfig::default())?;
    let state = if args.resume {
        let dir = last_dir(&args.out);
        let saved_cfg = Config::load(&dir.join(checkpoint::MODEL_CONFIG))?;
        if saved_cfg != model_cfg {
            bail!("{} was trained with another model config", dir.display());
        }
        let mut state = checkpoint::load(&dir, &mut varmap, Some(&mut opt))
            .with_context(|| format!("resuming from {}", dir.display()))?;
        if let Some(total) = args.extend_to {
            if total <= state.iteration {
                bail!("--extend-to {total}: the run is already at iteration {}", state.iteration);
            }
            state.train.iterations = total;
            state.train.schedule.total = total;
        }
        if state.train != fresh && args.extend_to.is_none() {
            tracing::warn!("resuming with the run's saved training settings; the command-line settings differ and are ignored");
        }
        tracing::info!(iteration = state.iteration, "resumed");
        state
    } else {
        if last_dir(&args.out).exists() {
            bail!("{} already holds a run; pass --resume or choose another --out", args.out.display());
        }
        match &args.init_from {
            Some(dir) => {
                let saved_cfg = Config::load(&dir.join(checkpoint::MODEL_CONFIG))
                    .with_context(|| format!("reading the model config of {}", dir.display()))?;
                if saved_cfg != model_cfg {
                    bail!("{} holds another model config than --preset/--model-config", dir.display());
                }
                varmap
                    .load(dir.join(checkpoint::WEIGHTS))
                    .with_context(|| format!("loading the weights of {}", dir.display()))?;
                tracing::info!(from = %dir.display(), "fine-tuning");
            }
            None => initialize(&varmap, args.seed)?,
        }
        RunState { iteration: 0, train: fresh, best_score: f64::INFINITY, best_iteration: 0, last_eval: None, wall_s: 0.0 }
    };
    let cfg = &state.train;
    apply_lr_gains(&mut opt, cfg)?;
    let scene = |seed: u64| SceneConfig { split: Split::Train, seed, max_points: args.max_points, ..SceneConfig::default() };
    let base = scene(cfg.seed);
    let configs = if args.sensor_variants { sensor_variants(&base) } else { vec![base] };
    let sources = configs
        .into_iter()
        .enumerate()
        // Each variant renders other frames (its own seed), not the same views re-noised.
        .map(|(i, c)| SceneSource::new(SceneGenerator::new(&library, SceneConfig { seed: c.seed ^ ((i as u64) << 20), ..c })?, args.pool_frames))
        .collect::<Result<Vec<_>, _>>()?;
    let source = CategoryWeighted::new(Mixture::new(sources)?, &args.category_weight)?;
    let held = HeldOut::new(held_out_objects(&scene(cfg.seed ^ HELD_OUT_SEED), &library, args.held_out_frames)?, cfg.seed);
    tracing::info!(
        preset = args.preset,
        sensor_variants = args.sensor_variants,
        category_weights = ?args.category_weight,
        parameters = model_cfg.num_parameters(),
        held_out = held.len(),
        iterations = cfg.iterations,
        batch = cfg.batch,
        "training on the train split"
    );
    let opts = RunOptions {
        out: args.out.clone(),
        checkpoint_every_s: args.checkpoint_minutes * 60.0,
        checkpoint_every_it: args.checkpoint_every,
        log_every: args.log_every,
        max_wall_s: args.max_minutes.map(|m| m * 60.0),
        eval_chunk: cfg.batch.max(16),
        progress: std::io::stderr().is_terminal(),
        keep_checkpoints: args.keep_checkpoints,
    };
    let eval_net = || -> anyhow::Result<Inference> { Ok(Inference(GeoRef::from_varmap(&model_cfg, &varmap, &device)?)) };
    let end = run_training(&net, &eval_net, &varmap, &model_cfg, &mut opt, state, &source, &held, &priors, &opts, &device)?;
    tracing::info!(
        iteration = end.iteration,
        best_iteration = end.best_iteration,
        best_held_out_loss = end.best_score,
        wall_s = end.wall_s,
        "done"
    );
    Ok(())
}
