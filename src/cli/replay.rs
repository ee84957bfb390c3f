//! `georef replay IN.mcap --out OUT.mcap`: refine every detection of a bag.

use anyhow::{bail, Context};
use candle_core::Device;
use georef::geometry::Category;
use georef::icp::{IcpConfig, IcpRefiner};
use georef::model::{Config, GeoRef};
use georef::priors::Priors;
use georef::refine::chain::Chain;
use georef::refine::gains::StepGains;
use georef::refine::select::KeepBestFit;
use georef::refine::{GeoRefRefiner, PoseRefiner, RefineOptions};
use georef::replay::{replay, ReplayOptions};
use georef::track::TrackerConfig;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

/// The refinement method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// The GeoReF network.
    Georef,
    /// The ICP baseline.
    Icp,
    /// GeoReF's iterations, then 4 ICP steps from its result (`refine::chain`).
    #[value(name = "georef+icp")]
    GeorefIcp,
}

/// Where the refiner comes from: shared by the subcommands that refine.
#[derive(Debug, Clone, clap::Args)]
pub struct RefinerArgs {
    /// Refinement method.
    #[arg(long, value_enum, default_value_t = Method::Georef)]
    pub method: Method,
    /// GeoReF weights (safetensors or the authors' .pth); a `<name>.json` config beside
    /// them wins over the paper's widths. Default: config/models/georef.safetensors.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Use randomly initialized weights (for demos and tests of the plumbing only).
    #[arg(long, conflicts_with = "model")]
    pub random_weights: bool,
    /// Directory of the category priors (`<category>.ply`).
    #[arg(long, default_value_os_t = Priors::shipped_dir())]
    pub priors: PathBuf,
    /// Replace one category's prior: `--prior mug=my_mug.ply` (repeatable).
    #[arg(long = "prior", value_name = "CATEGORY=FILE")]
    pub prior: Vec<String>,
    /// Report after each step the estimate that fits the observed cloud best so far,
    /// unless the newest is within this share of inlier points of it (`refine::select`).
    #[arg(long, value_name = "MARGIN")]
    pub keep_best_fit: Option<f32>,
    /// Apply every step's whole update (the paper's loop), ignoring the step gains
    /// shipped beside the weights (`<stem>.steps.json`, `georef calibrate`).
    #[arg(long)]
    pub paper_steps: bool,
}

/// ICP steps after GeoReF's in `--method georef+icp` (as many as the ICP baseline's).
const HYBRID_ICP_STEPS: usize = 4;

/// The default weights path, relative to the crate (the shipped model).
pub fn shipped_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/models/georef.safetensors")
}

/// [`georef::refine::load_network`] on the CPU, with a hint when the file is missing.
pub fn load_network(path: &Path) -> anyhow::Result<(GeoRef, StepGains)> {
    if !path.exists() {
        bail!("no model at {} (pass --model FILE, or --random-weights to test the plumbing)", path.display());
    }
    georef::refine::load_network(path, &Device::Cpu).map_err(anyhow::Error::msg)
}

impl RefinerArgs {
    /// Loads the priors and the model and builds the refiner.
    pub fn build(&self) -> anyhow::Result<Box<dyn PoseRefiner>> {
        let mut priors = Priors::load_dir(&self.priors).with_context(|| {
            format!("loading the category priors from {}", self.priors.display())
        })?;
        for spec in &self.prior {
            let (cat, file) = spec
                .split_once('=')
                .with_context(|| format!("--prior {spec:?}: expected CATEGORY=FILE"))?;
            let category: Category = cat.parse().with_context(|| format!("--prior {spec:?}"))?;
            priors
                .set(category, Path::new(file))
                .with_context(|| format!("--prior {spec:?}"))?;
        }
        let inner = self.build_method(priors)?;
        Ok(match self.keep_best_fit {
            Some(margin) => {
                if !(margin.is_finite() && (0.0..=1.0).contains(&margin)) {
                    bail!("--keep-best-fit {margin} must be within 0..=1");
                }
                Box::new(KeepBestFit::new(inner, margin))
            }
            None => inner,
        })
    }

    fn build_method(&self, priors: Priors) -> anyhow::Result<Box<dyn PoseRefiner>> {
        Ok(match self.method {
            Method::Icp => Box::new(IcpRefiner::new(&priors, IcpConfig::default())),
            Method::Georef => Box::new(self.georef(priors)?),
            Method::GeorefIcp => {
                let icp = IcpRefiner::new(&priors, IcpConfig::default());
                Box::new(Chain::new(self.georef(priors)?, icp, HYBRID_ICP_STEPS))
            }
        })
    }

    fn georef(&self, priors: Priors) -> anyhow::Result<GeoRefRefiner> {
        let device = Device::Cpu;
        let (model, gains) = if self.random_weights {
            let model = GeoRef::from_varmap(&Config::paper(), &candle_nn::VarMap::new(), &device)
                .context("initialising random weights")?;
            (model, StepGains::paper())
        } else {
            load_network(&self.model.clone().unwrap_or_else(shipped_model))?
        };
        let gains = if self.paper_steps { StepGains::paper() } else { gains };
        Ok(GeoRefRefiner::new(model, priors, device).with_step_gains(gains))
    }
}

/// Arguments of `georef replay`.
#[derive(clap::Args)]
pub struct Args {
    /// Input bag: an MCAP file or a rosbag2 directory (the replay layout, see
    /// docs/bag-layout.md).
    pub input: PathBuf,
    /// Output bag: the input's messages plus refined, status and markers; a rosbag2
    /// directory unless it ends in `.mcap`. Never one of the inputs.
    #[arg(long)]
    pub out: PathBuf,
    /// Refinement iterations.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=10))]
    pub iterations: u32,
    /// Seed of the point sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Incomplete frames held while pairing before the oldest is given up.
    #[arg(long, default_value_t = 64)]
    pub max_pending: usize,
    /// Tracking mode: refine a cloud without detection from its id's last refined pose
    /// (as the node's `tracking` parameter; docs/bag-layout.md states the id contract).
    #[arg(long)]
    pub tracking: bool,
    /// With --tracking: a track whose last refined pose is older than this is lost.
    #[arg(long, default_value_t = 500, requires = "tracking")]
    pub track_max_age_ms: u64,
    /// With --tracking: a fit inlier fraction under this ends a track.
    #[arg(long, default_value_t = 0.25, requires = "tracking")]
    pub track_min_fit: f64,
    /// With --tracking: refinement steps of a cloud seeded from its track.
    #[arg(long, default_value_t = 1, requires = "tracking", value_parser = clap::value_parser!(u32).range(1..=10))]
    pub track_iterations: u32,
    /// The refiner.
    #[command(flatten)]
    pub refiner: RefinerArgs,
}

/// Runs the replay and prints its summary (and metrics when the bag has ground truth).
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(0.0..=1.0).contains(&args.track_min_fit) {
        bail!("--track-min-fit {} must be within 0..=1", args.track_min_fit);
    }
    // Checked before the model loads, so a wrong --out fails at once (replay() checks
    // again right before writing).
    let input = georef::bag::BagInput::open(&args.input)
        .with_context(|| format!("opening {}", args.input.display()))?;
    let mut inputs: Vec<&Path> = input.files().iter().map(|f| f.as_path()).collect();
    inputs.push(&args.input);
    georef::atomic::refuse_overwriting(&inputs, &args.out).context("--out")?;
    let refiner = args.refiner.build()?;
    let options = ReplayOptions {
        refine: RefineOptions {
            iterations: args.iterations as usize,
            seed: args.seed,
            first_step: 1,
        },
        max_pending: args.max_pending,
        tracking: args.tracking.then_some(TrackerConfig {
            max_age: std::time::Duration::from_millis(args.track_max_age_ms),
            min_fit: args.track_min_fit,
            iterations: args.track_iterations as usize,
        }),
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} replay [{elapsed_precise}] {wide_bar} {bytes}/{total_bytes} ({eta})",
        )
        .expect("valid template"),
    );
    let summary = replay(
        &args.input,
        &args.out,
        refiner.as_ref(),
        &options,
        &mut |done, total| {
            bar.set_length(total);
            bar.set_position(done);
        },
    )
    .with_context(|| {
        format!(
            "replaying {} into {}",
            args.input.display(),
            args.out.display()
        )
    })?;
    bar.finish_and_clear();
    println!(
        "{} ({}) → {}",
        args.input.display(),
        refiner.name(),
        args.out.display()
    );
    print!("{}", summary.report());
    if !summary.damage.is_empty() {
        return Err(super::InputDamaged(format!(
            "{} is damaged ({} places, listed above); {} was written from the rest",
            args.input.display(),
            summary.damage.len(),
            args.out.display()
        ))
        .into());
    }
    Ok(())
}
