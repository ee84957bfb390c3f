//! `georef convert-real275`: the REAL275 test split (NOCS layout + object-deformnet
//! labels + CATRE initial poses) → one bag in the replay layout; or the train split
//! (labels and masks, ground truth only) → one bag for `georef train --bags`.

use std::path::PathBuf;

use anyhow::Context;
use georef::geometry::Camera;
use georef::real275::bag::write_bag;
use georef::real275::dataset::Options;
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of this subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// The NOCS `REAL` directory (holding `test_list.txt`, `real_test/scene_N/`, and
    /// for the train split `train_list.txt`, `real_train/scene_N/`).
    #[arg(long)]
    pub root: PathBuf,
    /// `test`: initial detections with their clouds plus ground truth, for replay;
    /// `train`: ground truth only, one cloud per instance cut by its mask, for training.
    #[arg(long, value_enum, default_value = "test")]
    pub split: SplitArg,
    /// CATRE's initial-pose JSON (e.g. `init_pose_spd_nocs_real.json`); test split only.
    #[arg(long, required_if_eq("split", "test"))]
    pub init: Option<PathBuf>,
    /// The bag to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The frame list (default: ROOT/test_list.txt, or ROOT/train_list.txt with
    /// `--split train`; any list works in either mode).
    #[arg(long)]
    pub list: Option<PathBuf>,
    /// Only these scenes, as numbers or `scene_N` (default: all).
    #[arg(long, num_args = 1.., value_delimiter = ',', value_parser = parse_scene)]
    pub scenes: Vec<u32>,
    /// Convert at most this many frames (after the scene filter).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Camera intrinsics `fx,fy,cx,cy` (default: the REAL275 camera).
    #[arg(long, value_parser = parse_intrinsics)]
    pub intrinsics: Option<Intrinsics>,
}

/// Which conversion `--split` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SplitArg {
    /// Initial detections + ground truth.
    Test,
    /// Ground truth only.
    Train,
}

/// `fx,fy,cx,cy`.
#[derive(Clone, Copy, Debug)]
pub struct Intrinsics([f64; 4]);

fn parse_intrinsics(s: &str) -> Result<Intrinsics, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v.as_slice() {
        [fx, fy, cx, cy] if v.iter().all(|x| x.is_finite()) && *fx > 0.0 && *fy > 0.0 => {
            Ok(Intrinsics([*fx, *fy, *cx, *cy]))
        }
        _ => Err("expected fx,fy,cx,cy: four finite numbers with fx, fy > 0".into()),
    }
}

fn parse_scene(s: &str) -> Result<u32, String> {
    let t = s.trim();
    t.strip_prefix("scene_")
        .unwrap_or(t)
        .parse()
        .map_err(|_| format!("{s:?} is not a scene number or scene_N"))
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let c = Camera::REAL275;
    let init = match args.split {
        SplitArg::Test => Some(args.init.context("--split test needs --init")?),
        SplitArg::Train if args.init.is_some() => {
            anyhow::bail!("--split train converts ground truth only; drop --init")
        }
        SplitArg::Train => None,
    };
    let opts = Options {
        root: args.root,
        init,
        list: args.list,
        scenes: args.scenes,
        limit: args.limit,
        intrinsics: args.intrinsics.map_or([c.fx, c.fy, c.cx, c.cy], |i| i.0),
    };
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:40}] {pos}/{len} frames, {elapsed} (eta {eta})")
            .expect("static template")
            .progress_chars("=> "),
    );
    bar.set_prefix("converting");
    let summary = write_bag(&opts, &args.out, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
    .with_context(|| format!("converting {} into {}", opts.root.display(), args.out.display()))?;
    bar.finish_and_clear();
    println!("wrote {}", args.out.display());
    println!("{summary}");
    if summary.frames_converted == 0 {
        anyhow::bail!("no frame could be converted");
    }
    Ok(())
}
