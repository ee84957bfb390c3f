//! `georef play`: publish a bag to DDS with its recorded timing (like `ros2 bag play`).

use anyhow::Context as _;
use georef::ros::play::{play, PlayOptions};
use georef::ros::qos::QosChoice;
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `georef play`.
#[derive(clap::Args)]
pub struct Args {
    /// The bag: an MCAP file or a rosbag2 directory (CDR messages).
    bag: PathBuf,
    /// Playback speed factor.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Start over at the end, until Ctrl-C.
    #[arg(long = "loop")]
    looped: bool,
    /// Only these topics (repeatable; all when absent).
    #[arg(long = "topic", value_name = "TOPIC")]
    topics: Vec<String>,
    /// Topic remapping FROM:=TO (repeatable).
    #[arg(long = "remap", short = 'r', value_name = "FROM:=TO")]
    remaps: Vec<String>,
    /// QoS the writers offer: reliable, sensor_data or best_effort.
    #[arg(long, default_value = "reliable")]
    qos: String,
    /// Wait up to SECS for a subscriber on every topic before playing.
    #[arg(long, value_name = "SECS", default_value_t = 0.0)]
    wait_for_subscribers: f64,
    /// After the last message is acknowledged, keep publishing this many seconds before
    /// leaving, so that slow readers take what they acknowledged (RustDDS readers lose it
    /// once the writer is gone).
    #[arg(long, value_name = "SECS", default_value_t = georef::ros::play::DEFAULT_LINGER.as_secs_f64())]
    linger: f64,
}

/// Plays the bag.
pub fn run(args: Args) -> anyhow::Result<()> {
    let qos = QosChoice::parse(&args.qos)
        .with_context(|| format!("--qos {:?} is not one of {}", args.qos, QosChoice::NAMES.join(", ")))?;
    let remaps = args
        .remaps
        .iter()
        .map(|r| r.split_once(":=").map(|(a, b)| (a.to_string(), b.to_string())).with_context(|| format!("--remap {r:?}: expected FROM:=TO")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    anyhow::ensure!(args.wait_for_subscribers.is_finite() && args.wait_for_subscribers >= 0.0, "--wait-for-subscribers must be >= 0");
    anyhow::ensure!(args.linger.is_finite() && (0.0..=3600.0).contains(&args.linger), "--linger must be between 0 and 3600 s");
    let summary = play(&PlayOptions {
        bag: args.bag,
        rate: args.rate,
        looped: args.looped,
        topics: args.topics,
        remaps,
        qos,
        wait_for_subscribers: Duration::from_secs_f64(args.wait_for_subscribers),
        linger: Duration::from_secs_f64(args.linger),
    })?;
    for (topic, n) in &summary.published {
        eprintln!("{topic}: {n} published");
    }
    for (topic, n) in &summary.skipped {
        eprintln!("{topic}: {n} skipped (not plain little-endian CDR)");
    }
    if !summary.damage.is_empty() {
        return Err(super::InputDamaged(format!(
            "the bag is damaged ({} places, logged above); the rest was played",
            summary.damage.len()
        ))
        .into());
    }
    Ok(())
}
