//! `georef play`: publish a bag's messages to DDS with their recorded timing.
//!
//! Messages go out byte for byte as recorded (no decoding), on `rt/<topic>` with the
//! DDS type name of the channel's schema, so any CDR bag plays, not only ours.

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
}

/// What was played.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlaySummary {
    /// Messages published, per topic.
    pub published: BTreeMap<String, u64>,
    /// Messages skipped (not plain CDR), per topic.
    pub skipped: BTreeMap<String, u64>,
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

struct Record {
    log_time: u64,
    channel: u16,
    data: Vec<u8>,
}

/// Plays the bag; returns when it ends (or at SIGINT/SIGTERM).
pub fn play(opts: &PlayOptions) -> anyhow::Result<PlaySummary> {
    anyhow::ensure!(opts.rate.is_finite() && opts.rate > 0.0, "--rate must be positive, got {}", opts.rate);
    let stop = StopFlag::on_signals()?;
    let bytes = std::fs::read(&opts.bag).with_context(|| format!("reading {}", opts.bag.display()))?;

    // Channels and records, in log-time order (rosbag2 writes them nearly so; sort to be sure).
    let mut channels: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut records = Vec::new();
    let mut summary = PlaySummary::default();
    for m in mcap::MessageStream::new(&bytes).with_context(|| format!("opening {}", opts.bag.display()))? {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("{}: stopping at damaged data: {e}", opts.bag.display());
                break;
            }
        };
        let topic = m.channel.topic.clone();
        if !opts.topics.is_empty() && !opts.topics.contains(&topic) {
            continue;
        }
        let schema = m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        if m.channel.message_encoding != "cdr" || dds_type_name(&schema).is_none() {
            *summary.skipped.entry(topic).or_default() += 1;
            continue;
        }
        channels.entry(m.channel.id).or_insert((topic, schema));
        records.push(Record { log_time: m.log_time, channel: m.channel.id, data: m.data.into_owned() });
    }
    records.sort_by_key(|r| r.log_time);
    drop(bytes);
    anyhow::ensure!(!records.is_empty(), "{} has no CDR messages to play", opts.bag.display());

    let env = DdsEnv::from_env()?;
    let context = env.context()?;
    let dp = context.domain_participant();
    let qos: QosPolicies = (&opts.qos.profile(50)).into();
    let publisher = dp.create_publisher(&qos)?;
    let mut writers: BTreeMap<u16, (String, DataWriter<RawCdr, RawAdapter>)> = BTreeMap::new();
    let mut dds_names = Vec::new();
    for (id, (topic, schema)) in &channels {
        let name = opts.remaps.iter().find(|(f, _)| f == topic).map(|(_, t)| t.clone()).unwrap_or_else(|| topic.clone());
        let dds_name = format!("rt{}", if name.starts_with('/') { name.clone() } else { format!("/{name}") });
        let type_name = dds_type_name(schema).expect("checked above");
        let t = dp.create_topic(dds_name.clone(), type_name, &qos, TopicKind::NoKey)?;
        dds_names.push(dds_name);
        writers.insert(*id, (name, publisher.create_datawriter_no_key::<RawCdr, RawAdapter>(&t, None)?));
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

    let t0 = records[0].log_time;
    let span = records.last().map_or(0, |r| r.log_time - t0);
    loop {
        let start = Instant::now();
        for r in &records {
            if stop.is_set() {
                return Ok(summary);
            }
            let due = Duration::from_nanos(((r.log_time - t0) as f64 / opts.rate) as u64);
            stop.sleep(due.saturating_sub(start.elapsed()));
            let (topic, writer) = &writers[&r.channel];
            let raw = match RawCdr::from_bag_bytes(&r.data) {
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
        if !opts.looped || stop.is_set() {
            break;
        }
        // Keep the recorded gap between the last and the first message of the next round.
        stop.sleep(Duration::from_nanos((span as f64 / opts.rate / records.len().max(1) as f64) as u64));
    }
    // Let reliable readers fetch what they missed before the writers go away.
    for (_, w) in writers.values() {
        let _ = w.wait_for_acknowledgments(Duration::from_secs(2));
    }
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
