//! `georef eval`: the NOCS metrics of a bag's predictions or of a JSON results file.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::ArgGroup;

use georef::eval::{self, Metrics};

/// How the metrics are printed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// A text table: one row per category and the mean.
    Table,
    /// `{"mean": {...}, "per_class": {...}}`, in percent.
    Json,
}

/// Arguments of this subcommand.
#[derive(clap::Args)]
#[command(group(ArgGroup::new("source").required(true).args(["bag", "json"])))]
pub struct Args {
    /// An MCAP file or rosbag2 directory holding predictions and ground truth.
    pub bag: Option<PathBuf>,
    /// A JSON results file: {"frames":[{"id", "gt":[...], "pred":[...]}]}.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// The Detection3DArray topic scored (e.g. /georef/detections for the initial poses).
    #[arg(long, default_value = georef::frame::TOPIC_REFINED)]
    pub predictions: String,
    /// The Detection3DArray topic of the ground truth.
    #[arg(long, default_value = georef::frame::TOPIC_GROUND_TRUTH)]
    pub ground_truth: String,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut damaged = None;
    let frames = match (&args.json, &args.bag) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            eval::frames_from_json(&text).with_context(|| format!("in {}", path.display()))?
        }
        (None, Some(bag)) => {
            let read = eval::bag::frames_from_bag(bag, &args.predictions, &args.ground_truth)
                .with_context(|| format!("scoring {} in {}", args.predictions, bag.display()))?;
            for d in &read.damage {
                tracing::warn!("{} is damaged, scoring the rest: {d}", bag.display());
            }
            if !read.damage.is_empty() {
                damaged = Some(format!(
                    "{} is damaged ({} places); {} frames scored from the rest",
                    bag.display(),
                    read.damage.len(),
                    read.frames.len()
                ));
            }
            if read.unpaired_predictions > 0 {
                tracing::warn!(
                    "{} prediction stamps have no ground truth and are not scored",
                    read.unpaired_predictions
                );
            }
            read.frames
        }
        (None, None) => anyhow::bail!("give a bag or --json FILE"),
    };
    let metrics = eval::evaluate(&frames);
    // A replay that tracked: how the estimates hold up between detections.
    let tracked = match &args.bag {
        Some(bag) if args.predictions == georef::frame::TOPIC_REFINED => {
            eval::sequence::sequence_from_bag(bag).ok().filter(|seq| seq.tracked_statuses > 0)
        }
        _ => None,
    };
    print(&metrics, tracked.as_ref(), args.format)?;
    match damaged {
        Some(d) => Err(super::InputDamaged(d).into()),
        None => Ok(()),
    }
}

fn print(metrics: &Metrics, tracked: Option<&eval::sequence::Sequence>, format: Format) -> anyhow::Result<()> {
    match format {
        Format::Table => {
            print!("{}", metrics.table());
            if let Some(seq) = tracked {
                println!("\nby frames since detection (mean over the categories present, %):");
                print!("{}", seq.bucket_table(&eval::sequence::Variant::ALL));
            }
        }
        Format::Json => {
            if metrics.ignored_predictions > 0 {
                tracing::warn!(
                    "predictions ignored for a negative score: {}",
                    metrics.ignored_predictions
                );
            }
            let mut out = serde_json::to_value(metrics)?;
            if let (Some(seq), Some(map)) = (tracked, out.as_object_mut()) {
                map.insert("by_frames_since_detection".into(), seq.buckets_json()?);
            }
            println!("{}", serde_json::to_string_pretty(&out)?);
        }
    }
    Ok(())
}
