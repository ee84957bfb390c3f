//! `georef record`: record DDS topics into an MCAP bag (rosbag2 layout).

use anyhow::Context as _;
use georef::ros::qos::QosChoice;
use georef::ros::record::{record, RecordOptions};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `georef record`.
#[derive(clap::Args)]
pub struct Args {
    /// The bag to write: a rosbag2 directory (metadata.yaml + MCAP, as `ros2 bag record`
    /// writes), or a single MCAP file when the name ends in `.mcap`.
    #[arg(long, short = 'o')]
    out: PathBuf,
    /// Topics to record: NAME (type found by discovery) or NAME:pkg/msg/Type.
    #[arg(required = true)]
    topics: Vec<String>,
    /// Reader QoS: reliable, sensor_data or best_effort.
    #[arg(long, default_value = "reliable")]
    qos: String,
    /// Stop after SECS seconds.
    #[arg(long, value_name = "SECS")]
    duration: Option<f64>,
    /// Stop after N messages in all.
    #[arg(long, value_name = "N")]
    max_messages: Option<u64>,
}

/// Records until Ctrl-C/SIGTERM (or a limit), then finalizes the bag.
pub fn run(args: Args) -> anyhow::Result<()> {
    let qos = QosChoice::parse(&args.qos)
        .with_context(|| format!("--qos {:?} is not one of {}", args.qos, QosChoice::NAMES.join(", ")))?;
    if let Some(d) = args.duration {
        anyhow::ensure!(d.is_finite() && d > 0.0, "--duration must be positive");
    }
    let summary = record(&RecordOptions {
        out: args.out.clone(),
        topics: args.topics,
        qos,
        duration: args.duration.map(Duration::from_secs_f64),
        max_messages: args.max_messages,
    })?;
    for (topic, n) in &summary.written {
        eprintln!("{topic}: {n} messages");
    }
    for (topic, n) in &summary.undecodable {
        eprintln!("{topic}: {n} samples did not decode");
    }
    for topic in &summary.never_seen {
        eprintln!("{topic}: never published");
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
