//! `georef train`: trains GeoReF on synthetic views of the 18 REAL275 train instances,
//! on recorded bags with ground truth (`--bags`), or on a mix of both.

use anyhow::{bail, Context};
use candle_core::Device;
use candle_nn::VarMap;
use georef::geometry::Camera;
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::synth::{ModelLibrary, SceneConfig, SceneGenerator, Split};
use georef::train::checkpoint::{self, RunState};
use georef::geometry::Category;
use georef::train::bags::{file_identities, BagReport, BagSet};
use georef::train::data::{held_out_objects, sensor_variants, CategoryWeighted, Mixture, RenderedScenes, SceneSource};
use georef::train::source::TrainingData;
use georef::train::init::{initialize, load_resized_point_slots};
use georef::train::noise::{Augment, InitNoise};
use georef::train::optim::{AdamW, AdamWConfig, Schedule};
use georef::train::run::{last_dir, run as run_training, RunOptions};
use georef::train::loss::RotLoss;
use georef::train::trainer::{apply_lr_gains, HeldOut, Inference, OutputGains, StepSampling, TrainConfig};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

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
    /// Points per cloud (observed and prior) instead of the preset's or config's; with
    /// `--init-from` a network of another point count, the heads' point-slot weights
    /// are resampled (`train::init::load_resized_point_slots`).
    #[arg(long)]
    num_points: Option<usize>,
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
    /// of another run) or of a weights file with its `<stem>.json` config beside it
    /// (`config/models/georef.safetensors`), with a fresh optimiser and schedule:
    /// fine-tuning.
    #[arg(long, conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// Train on recorded bags (MCAP files, or rosbag2 directories): every
    /// object cloud with a `/georef/ground_truth` entry of its id and stamp.
    #[arg(long, num_args = 1..)]
    bags: Vec<PathBuf>,
    /// With `--bags`: the fraction of the samples drawn from rendered scenes instead.
    #[arg(long, default_value_t = 0.0, requires = "bags")]
    synthetic_share: f64,
    /// Evaluate checkpoints (and choose `best/`) on this bag instead of rendered
    /// held-out frames; it must not be one of the training bags.
    #[arg(long)]
    validate: Option<PathBuf>,
    /// At most this many samples of the validation bag (a seeded choice over the bag).
    #[arg(long, default_value_t = 256)]
    validate_max: usize,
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
    /// Rotation loss of the categories that are not symmetric: `angular` (the release,
    /// `1 − cos θ`) or `columns` (L1 of the rotation's columns, linear in the angle).
    #[arg(long, value_enum, default_value = "angular")]
    rot_loss: RotLoss,
    /// Weight of the translation terms in the loss (the release: 1). Above 1 it
    /// strengthens the weakest signal the shared features get (docs/training.md,
    /// "Session 15").
    #[arg(long, default_value_t = 1.0)]
    trans_loss_weight: f64,
    /// Initial-pose noise: `widened` (covers SPD-like errors), `detector` (widened, with
    /// depth-stretched translation errors and sizes pulled towards the train instances'
    /// mean size), `release`, or `rotation` (the release's rotation noise, exact
    /// translation and size).
    #[arg(long, default_value = "widened")]
    noise: String,
    /// Frames in the training pool (train split; each rendered once, then cached).
    #[arg(long, default_value_t = 3000)]
    pool_frames: u64,
    /// Mix the default sensor and mask model with three others (`train::data::
    /// sensor_variants`: noisier, cleaner, leaky masks), each with its own frame pool.
    #[arg(long)]
    sensor_variants: bool,
    /// More laptops: each train laptop also appears with its lid turned by these angles
    /// (degrees, comma-separated, e.g. `-12,12,24`; positive opens it further). The
    /// held-out set keeps the instances as they are.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    laptop_lid_deg: Vec<f64>,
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

/// The run directory's record of what it trains and validates on.
const DATA_RECORD: &str = "data.json";

/// What `data.json` holds: the bags, what each contributes, the mix, and how the
/// rendered scenes are drawn.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct DataRecord {
    bags: Vec<BagReport>,
    synthetic_share: f64,
    validate: Option<BagReport>,
    /// Absent in runs recorded before it existed: their resumption is not checked.
    #[serde(default)]
    scenes: Option<SceneOptions>,
}

/// The options that decide which rendered frames a run draws: a resumed run must
/// draw from the same pools, or it silently trains on other data than it started on.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct SceneOptions {
    sensor_variants: bool,
    category_weight: Vec<(Category, f64)>,
    laptop_lid_deg: Vec<f64>,
    pool_frames: u64,
    held_out_frames: u64,
    max_points: usize,
}

impl SceneOptions {
    fn of(args: &Args) -> SceneOptions {
        SceneOptions {
            sensor_variants: args.sensor_variants,
            category_weight: args.category_weight.clone(),
            laptop_lid_deg: args.laptop_lid_deg.clone(),
            pool_frames: args.pool_frames,
            held_out_frames: args.held_out_frames,
            max_points: args.max_points,
        }
    }

    /// The command-line flags that would reproduce these options.
    fn flags(&self) -> String {
        let mut f = Vec::new();
        if self.sensor_variants {
            f.push("--sensor-variants".to_string());
        }
        f.extend(self.category_weight.iter().map(|(c, w)| format!("--category-weight {c}={w}")));
        if !self.laptop_lid_deg.is_empty() {
            let d: Vec<String> = self.laptop_lid_deg.iter().map(|d| d.to_string()).collect();
            f.push(format!("--laptop-lid-deg={}", d.join(",")));
        }
        f.push(format!("--pool-frames {} --held-out-frames {} --max-points {}", self.pool_frames, self.held_out_frames, self.max_points));
        f.join(" ")
    }
}

/// The weights and model config of `--init-from`: a checkpoint directory, or a
/// `.safetensors` file with its `<stem>.json` (the layout `georef replay --model` reads).
fn init_files(from: &Path) -> (PathBuf, PathBuf) {
    if from.is_dir() {
        (from.join(checkpoint::WEIGHTS), from.join(checkpoint::MODEL_CONFIG))
    } else {
        (from.to_path_buf(), from.with_extension("json"))
    }
}

/// The focal lengths all `reports` agree on (to 0.5 %), if they list any.
fn bag_focal(reports: &[&BagReport]) -> anyhow::Result<Option<[f64; 2]>> {
    let all: Vec<[f64; 2]> = reports.iter().flat_map(|r| r.cameras.iter().copied()).collect();
    let Some(&first) = all.first() else { return Ok(None) };
    let close = |a: f64, b: f64| (a - b).abs() <= 5e-3 * b;
    if let Some(other) = all.iter().find(|c| !close(c[0], first[0]) || !close(c[1], first[1])) {
        bail!(
            "the bags were recorded with different cameras (fx, fy = {first:?} and {other:?}); the translation update is in pixels, so train one camera per run"
        );
    }
    Ok(Some(first))
}

/// Logs what each bag contributes.
fn log_reports(role: &str, reports: &[BagReport]) {
    for r in reports {
        let skipped: Vec<String> = r.skipped.iter().map(|(k, v)| format!("{k} {v}")).collect();
        tracing::info!(
            bag = %r.path.display(),
            files = r.files.len(),
            samples = r.samples,
            per_category = ?r.per_category,
            skipped = if skipped.is_empty() { "none".to_string() } else { skipped.join(", ") },
            truth_without_cloud = r.truth_without_cloud,
            "{role} bag"
        );
        if r.samples == 0 {
            tracing::warn!(bag = %r.path.display(), "the {role} bag contributes no sample");
        }
    }
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let device = Device::Cpu;
    let model_cfg = match (&args.model_config, args.preset.as_str()) {
        (Some(p), _) => Config::load(p).with_context(|| format!("reading {}", p.display()))?,
        (None, "compact") => Config::compact(),
        (None, "paper") => Config::paper(),
        (None, other) => bail!("unknown preset {other:?} (expected compact or paper)"),
    };
    let model_cfg = match args.num_points {
        Some(n) => {
            let cfg = Config { num_points: n, ..model_cfg };
            cfg.validate().context("--num-points")?;
            cfg
        }
        None => model_cfg,
    };
    let models_dir = args.models.clone().unwrap_or_else(ModelLibrary::default_dir);
    let noise = match args.noise.as_str() {
        "widened" => InitNoise::widened(),
        "detector" => {
            let library = ModelLibrary::load(&models_dir).with_context(|| format!("loading models from {}", models_dir.display()))?;
            let means = library.mean_sizes(Split::Train).context("--noise detector needs a train instance of every category")?;
            InitNoise::detector(means)
        }
        "release" => InitNoise::release(),
        "rotation" => InitNoise::rotation_only(),
        other => bail!("unknown noise {other:?} (expected widened, detector, release or rotation)"),
    };
    if args.batch == 0 || args.iterations == 0 || args.steps == 0 {
        bail!("--batch, --iterations and --steps must be positive");
    }
    let lr_ok = args.lr.is_finite() && args.lr > 0.0;
    if !lr_ok || !(0.0..=1.0).contains(&args.anneal_start) {
        bail!("--lr must be positive and --anneal-start in [0, 1]");
    }
    if !(0.0..=1.0).contains(&args.synthetic_share) {
        bail!("--synthetic-share must lie in [0, 1]");
    }
    if !(args.trans_loss_weight.is_finite() && args.trans_loss_weight > 0.0) {
        bail!("--trans-loss-weight {} must be finite and positive", args.trans_loss_weight);
    }
    let bags = if args.bags.is_empty() {
        None
    } else {
        let set = BagSet::open(&args.bags).context("indexing the training bags")?;
        log_reports("training", set.reports());
        Some(set)
    };
    let validation = match &args.validate {
        None => None,
        Some(v) => {
            let ids = file_identities(v).with_context(|| format!("reading {}", v.display()))?;
            for b in &args.bags {
                if file_identities(b)?.iter().any(|i| ids.contains(i)) {
                    bail!("--validate {} is (or shares a file with) the training bag {}: validate on a bag the run does not train on", v.display(), b.display());
                }
            }
            let set = BagSet::open_with_initial(std::slice::from_ref(v)).context("indexing the validation bag")?;
            log_reports("validation", set.reports());
            Some(set)
        }
    };
    let mut reports: Vec<&BagReport> = bags.iter().flat_map(|b| b.reports()).collect();
    reports.extend(validation.iter().flat_map(|b| b.reports()));
    let camera = Camera::REAL275;
    let (fx, fy) = match bag_focal(&reports)? {
        Some([fx, fy]) => {
            let rendered = args.synthetic_share > 0.0 || bags.is_none() || validation.is_none();
            if rendered && ((fx - camera.fx).abs() > 5e-3 * camera.fx || (fy - camera.fy).abs() > 5e-3 * camera.fy) {
                tracing::warn!(fx, fy, "the bags' camera differs from the rendered scenes' (REAL275); the run uses the bags' focal lengths for both");
            }
            (fx, fy)
        }
        None => (camera.fx, camera.fy),
    };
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
        fx,
        fy,
        clip_grad: (args.clip_grad > 0.0).then_some(args.clip_grad),
        output_gains: OutputGains { xy: args.lr_gain_xy, z: args.lr_gain_z, size: args.lr_gain_size, rot: args.lr_gain_rot },
        rot_loss: args.rot_loss,
        trans_loss_weight: args.trans_loss_weight,
    };
    let needs_scenes = bags.is_none() || args.synthetic_share > 0.0 || validation.is_none();
    let library = if needs_scenes {
        Some(ModelLibrary::load(&models_dir).with_context(|| format!("loading models from {}", models_dir.display()))?)
    } else {
        None
    };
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
                let (weights, config) = init_files(dir);
                let saved_cfg = Config::load(&config)
                    .with_context(|| format!("reading the model config of {}", dir.display()))?;
                let same_but_points = Config { num_points: model_cfg.num_points(), ..saved_cfg.clone() };
                if same_but_points != model_cfg {
                    bail!("{} holds another model config than --preset/--model-config (only num_points may differ)", dir.display());
                }
                if saved_cfg.num_points() == model_cfg.num_points() {
                    varmap
                        .load(&weights)
                        .with_context(|| format!("loading the weights of {}", dir.display()))?;
                } else {
                    let resized = load_resized_point_slots(&varmap, &weights, saved_cfg.num_points(), model_cfg.num_points())
                        .with_context(|| format!("loading the weights of {} with their point slots resized", dir.display()))?;
                    tracing::info!(from = saved_cfg.num_points(), to = model_cfg.num_points(), variables = resized.len(), "point slots resized");
                }
                tracing::info!(from = %dir.display(), "fine-tuning");
            }
            None => initialize(&varmap, args.seed)?,
        }
        RunState { iteration: 0, train: fresh, best_score: f64::INFINITY, best_iteration: 0, last_eval: None, wall_s: 0.0 }
    };
    let cfg = &state.train;
    apply_lr_gains(&mut opt, cfg)?;
    let record = DataRecord {
        bags: bags.iter().flat_map(|b| b.reports().to_vec()).collect(),
        synthetic_share: if bags.is_some() { args.synthetic_share } else { 1.0 },
        validate: validation.as_ref().and_then(|v| v.reports().first().cloned()),
        scenes: Some(SceneOptions::of(&args)),
    };
    let record_path = args.out.join(DATA_RECORD);
    if args.resume && record_path.exists() {
        let saved: DataRecord = checkpoint::read_json(&record_path)?;
        let paths = |r: &DataRecord| (r.bags.iter().map(|b| b.path.clone()).collect::<Vec<_>>(), r.synthetic_share, r.validate.as_ref().map(|v| v.path.clone()));
        if paths(&saved) != paths(&record) {
            bail!("{} trained on other data ({}); resume with the same --bags, --synthetic-share and --validate", args.out.display(), record_path.display());
        }
        if let (Some(was), Some(now)) = (&saved.scenes, &record.scenes) {
            if was != now {
                bail!(
                    "{} drew its rendered scenes with other options ({}); resume with: {}",
                    args.out.display(),
                    record_path.display(),
                    was.flags()
                );
            }
        }
    } else {
        std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
        std::fs::write(&record_path, serde_json::to_string_pretty(&record)? + "\n").with_context(|| format!("writing {}", record_path.display()))?;
    }
    let scene = |seed: u64| SceneConfig { split: Split::Train, seed, max_points: args.max_points, ..SceneConfig::default() };
    let rendered = |lib: &ModelLibrary| -> anyhow::Result<RenderedScenes> {
        let base = SceneConfig { laptop_lid_deg: args.laptop_lid_deg.clone(), ..scene(cfg.seed) };
        let configs = if args.sensor_variants { sensor_variants(&base) } else { vec![base] };
        let sources = configs
            .into_iter()
            .enumerate()
            // Each variant renders other frames (its own seed), not the same views re-noised.
            .map(|(i, c)| SceneSource::new(SceneGenerator::new(lib, SceneConfig { seed: c.seed ^ ((i as u64) << 20), ..c })?, args.pool_frames))
            .collect::<Result<Vec<_>, _>>()?;
        CategoryWeighted::new(Mixture::new(sources)?, &args.category_weight)
    };
    let scenes = match &library {
        Some(lib) if bags.is_none() || args.synthetic_share > 0.0 => Some(rendered(lib)?),
        _ => None,
    };
    let source = match (bags, scenes) {
        (Some(b), Some(s)) => TrainingData::mixed(b, s, args.synthetic_share)?,
        (Some(b), None) => TrainingData::Bags(b),
        (None, Some(s)) => TrainingData::Scenes(s),
        (None, None) => bail!("nothing to train on"),
    };
    let held = match (&validation, &library) {
        (Some(v), _) => {
            let noise = cfg.noise.clone();
            let pairs = v.held_out(args.validate_max, cfg.seed ^ HELD_OUT_SEED, |gt, category, rng| noise.sample(gt, category, rng))?;
            tracing::info!(
                samples = pairs.len(),
                bag_initial_poses = v.initial_count().min(pairs.len()),
                "validating on {}",
                v.reports()[0].path.display()
            );
            HeldOut::new(pairs, cfg.seed)
        }
        (None, Some(lib)) => HeldOut::new(held_out_objects(&scene(cfg.seed ^ HELD_OUT_SEED), lib, args.held_out_frames)?, cfg.seed),
        (None, None) => bail!("no held-out data"),
    };
    if source.bags().is_some() && validation.is_none() {
        tracing::warn!("training on bags but choosing checkpoints on rendered frames; pass --validate BAG to choose them on recorded data");
    }
    tracing::info!(
        preset = args.preset,
        sensor_variants = args.sensor_variants,
        category_weights = ?args.category_weight,
        laptop_lid_deg = ?args.laptop_lid_deg,
        parameters = model_cfg.num_parameters(),
        held_out = held.len(),
        iterations = cfg.iterations,
        batch = cfg.batch,
        "training"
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
    if let Some(b) = source.bags() {
        for (r, n) in b.reports().iter().zip(b.drawn()) {
            tracing::info!(bag = %r.path.display(), draws = n, samples = r.samples, "drawn from bag in this invocation");
        }
    }
    tracing::info!(
        iteration = end.iteration,
        best_iteration = end.best_iteration,
        best_held_out_loss = end.best_score,
        wall_s = end.wall_s,
        "done"
    );
    Ok(())
}
