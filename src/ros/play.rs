//! `georef play`: publish a bag's messages to DDS with their recorded timing.
//!
//! Messages go out byte for byte as recorded (no decoding), on `rt/<topic>` with the
//! DDS type name of the channel's schema, so any CDR bag plays, not only ours.

use crate::bag::BagInput;
use crate::ros::context::DdsEnv;
use crate::ros::qos::QosChoice;
use crate::ros::raw::{RawAdapter, RawCdr};
use crate::ros::shutdown::StopFlag;
use anyhow::Context as _;
use ros2_client::dds::rustdds::{no_key::DataWriter, QosPolicies, TopicKind};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What to play and how.
#[derive(Debug, Clone)]
pub struct PlayOptions {
    /// The MCAP bag.
    pub bag: PathBuf,
    /// Speed factor (2 = twice as fast).
    pub rate: f64,
    /// Start over at the end, until interrupted.
    pub looped: bool,
    /// Only these topics (all when empty).
    pub topics: Vec<String>,
    /// Topic remapping (exact names).
    pub remaps: Vec<(String, String)>,
    /// QoS the writers offer.
    pub qos: QosChoice,
    /// Before the first message, wait up to this long for every writer to match a reader.
    pub wait_for_subscribers: Duration,
    /// After the last message is acknowledged, keep the writers this long before leaving
    /// (see [`DEFAULT_LINGER`]).
    pub linger: Duration,
}

/// How long the writers outlive the last acknowledgement by default.
///
/// A RustDDS 0.15.1 reader (this project's node and recorder among them) hides every
/// sample it has acknowledged but not yet handed to its application once the writer is
/// gone: removing the writer drops its entry in the reader's `received_reliably_before`
/// map, and the reliable read range of that writer becomes empty (`dds_cache.rs`,
/// `forget_reliable_writer` and `get_changes_in_range_reliable`). A node whose intake
/// thread waits for a core while the network runs can take its last input after the
/// player has left (in the CI failure the player left within tens of milliseconds of its
/// last message), and loses it.
pub const DEFAULT_LINGER: Duration = Duration::from_secs(1);

/// What was played.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlaySummary {
    /// Messages published, per topic.
    pub published: BTreeMap<String, u64>,
    /// Messages skipped (not plain CDR), per topic.
    pub skipped: BTreeMap<String, u64>,
    /// Damage met in the bag (each place once, from the first pass); the rest played.
    pub damage: Vec<String>,
}

/// The DDS type name of a ROS type: `pkg/msg/Type` → `pkg::msg::dds_::Type_`.
pub fn dds_type_name(ros_type: &str) -> Option<String> {
    let parts: Vec<&str> = ros_type.split('/').collect();
    match parts.as_slice() {
        [pkg, kind, name] if !pkg.is_empty() && !name.is_empty() => Some(format!("{pkg}::{kind}::dds_::{name}_")),
        [pkg, name] if !pkg.is_empty() && !name.is_empty() => Some(format!("{pkg}::msg::dds_::{name}_")),
        _ => None,
    }
}

/// The topics of a bag and their ROS types (first pass, streaming).
fn bag_topics(bag: &BagInput, opts: &PlayOptions, damage: &mut Vec<String>) -> BTreeMap<String, String> {
    let mut topics = BTreeMap::new();
    for m in bag.messages() {
        match m {
            Ok(m) => {
                if opts.topics.is_empty() || opts.topics.iter().any(|t| t == m.topic()) {
                    topics.entry(m.topic().to_string()).or_insert_with(|| m.schema_name().to_string());
                }
            }
            Err(d) => {
                tracing::warn!("damaged, playing the rest: {d}");
                damage.push(d.to_string());
            }
        }
    }
    topics
}

/// Plays the bag; returns when it ends (or at SIGINT/SIGTERM). Messages stream from
/// the file while playing, so memory stays flat whatever the bag's size.
pub fn play(opts: &PlayOptions) -> anyhow::Result<PlaySummary> {
    anyhow::ensure!(opts.rate.is_finite() && opts.rate > 0.0, "--rate must be positive, got {}", opts.rate);
    let stop = StopFlag::on_signals()?;
    let bag = BagInput::open(&opts.bag).with_context(|| format!("opening {}", opts.bag.display()))?;
    let mut summary = PlaySummary::default();
    let topics = bag_topics(&bag, opts, &mut summary.damage);
    anyhow::ensure!(!topics.is_empty(), "{} has no messages to play", opts.bag.display());

    let env = DdsEnv::from_env()?;
    let context = env.context()?;
    let played = play_on(&context, opts, &topics, &bag, &stop, summary);
    // The writers are gone with `play_on`; peers drop them at once (see `goodbye`).
    crate::ros::goodbye::leave(context, &env);
    played
}

fn play_on(
    context: &ros2_client::Context,
    opts: &PlayOptions,
    topics: &BTreeMap<String, String>,
    bag: &BagInput,
    stop: &StopFlag,
    mut summary: PlaySummary,
) -> anyhow::Result<PlaySummary> {
    let dp = context.domain_participant();
    let qos: QosPolicies = (&opts.qos.profile(50)).into();
    let publisher = dp.create_publisher(&qos)?;
    let mut writers: BTreeMap<String, (String, DataWriter<RawCdr, RawAdapter>)> = BTreeMap::new();
    let mut dds_names = Vec::new();
    for (topic, schema) in topics {
        let Some(type_name) = dds_type_name(schema) else {
            tracing::warn!("{topic}: schema {schema:?} names no ROS type; not played");
            continue;
        };
        let name = opts.remaps.iter().find(|(f, _)| f == topic).map(|(_, t)| t.clone()).unwrap_or_else(|| topic.clone());
        let dds_name = format!("rt{}", if name.starts_with('/') { name.clone() } else { format!("/{name}") });
        let t = dp.create_topic(dds_name.clone(), type_name, &qos, TopicKind::NoKey)?;
        dds_names.push(dds_name);
        writers.insert(topic.clone(), (name, publisher.create_datawriter_no_key::<RawCdr, RawAdapter>(&t, None)?));
    }

    let wait_start = Instant::now();
    while wait_start.elapsed() < opts.wait_for_subscribers && !stop.is_set() {
        let readers = dp.discovered_readers();
        if dds_names.iter().all(|n| readers.iter().any(|r| &r.subscription_topic_data.topic_name == n)) {
            break;
        }
        stop.sleep(Duration::from_millis(20));
    }
    // Discovery settles a little after the first match; give the other side a moment.
    if !opts.wait_for_subscribers.is_zero() {
        stop.sleep(Duration::from_millis(200));
    }

    loop {
        let start = Instant::now();
        let mut t0: Option<u64> = None;
        let mut last = 0u64;
        for m in bag.messages() {
            if stop.is_set() {
                return Ok(summary);
            }
            // Damage was reported by the first pass; the messages around it still play.
            let Ok(m) = m else { continue };
            let Some((topic, writer)) = writers.get(m.topic()) else { continue };
            let first = *t0.get_or_insert(m.log_time());
            last = last.max(m.log_time());
            let offset = m.log_time().saturating_sub(first);
            let due = Duration::from_nanos((offset as f64 / opts.rate) as u64);
            stop.sleep(due.saturating_sub(start.elapsed()));
            let raw = match RawCdr::from_bag_bytes(m.data()) {
                Ok(raw) if raw.little_endian => raw,
                Ok(_) | Err(_) => {
                    *summary.skipped.entry(topic.clone()).or_default() += 1;
                    continue;
                }
            };
            match writer.write(raw, None) {
                Ok(()) => *summary.published.entry(topic.clone()).or_default() += 1,
                Err(e) => {
                    tracing::warn!("{topic}: write failed: {e:?}");
                    *summary.skipped.entry(topic.clone()).or_default() += 1;
                }
            }
        }
        if !opts.looped || stop.is_set() || t0.is_none() {
            break;
        }
        // One mean message gap between the end of a round and the start of the next.
        let n: u64 = summary.published.values().sum::<u64>().max(1);
        let span = last.saturating_sub(t0.unwrap_or(last));
        stop.sleep(Duration::from_nanos((span as f64 / opts.rate / n as f64) as u64));
    }
    // Let reliable readers fetch what they missed before the writers go away.
    let unacknowledged: Vec<&str> = writers
        .iter()
        .filter(|(_, (_, w))| !matches!(w.wait_for_acknowledgments(Duration::from_secs(2)), Ok(true)))
        .map(|(topic, _)| topic.as_str())
        .collect();
    if !unacknowledged.is_empty() {
        tracing::warn!("not every reader acknowledged the last messages of {} within 2 s", unacknowledged.join(", "));
    }
    // Acknowledged is not yet taken: see `DEFAULT_LINGER`.
    stop.sleep(opts.linger);
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dds_type_names() {
        assert_eq!(dds_type_name("sensor_msgs/msg/CameraInfo").as_deref(), Some("sensor_msgs::msg::dds_::CameraInfo_"));
        assert_eq!(dds_type_name("georef_msgs/ObjectCloudArray").as_deref(), Some("georef_msgs::msg::dds_::ObjectCloudArray_"));
        assert_eq!(dds_type_name("nonsense"), None);
        assert_eq!(dds_type_name(""), None);
    }
}
