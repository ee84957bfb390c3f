//! `georef record`: write DDS topics into an MCAP bag in the rosbag2 layout.
//!
//! A topic's type comes from DDS discovery (or `TOPIC:pkg/msg/Type`); the types the
//! crate knows are recorded with their full `ros2msg` schema through the bag writer.
//! The bag is finalized (summary, index) on Ctrl-C, SIGTERM, `--duration` or
//! `--max-messages`, so it is always readable.

use crate::bag::{self, BagWriter, Qos};
use crate::msgs::diagnostic_msgs::DiagnosticArray;
use crate::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray, RefinementStatus};
use crate::msgs::sensor_msgs::{CameraInfo, PointCloud2};
use crate::msgs::vision_msgs::Detection3DArray;
use crate::msgs::visualization_msgs::MarkerArray;
use crate::msgs::RosMessage;
use crate::ros::context::DdsEnv;
use crate::ros::qos::QosChoice;
use anyhow::Context as _;
use futures::StreamExt;
use ros2_client::{MessageTypeName, Name, Node, NodeName, NodeOptions};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// What to record and until when.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The bag to write.
    pub out: PathBuf,
    /// Topics, each `NAME` (type discovered) or `NAME:pkg/msg/Type`.
    pub topics: Vec<String>,
    /// QoS of the readers (`reliable` does not match best-effort writers).
    pub qos: QosChoice,
    /// Stop after this long.
    pub duration: Option<Duration>,
    /// Stop after this many messages in all.
    pub max_messages: Option<u64>,
}

/// What was recorded.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordSummary {
    /// Messages written, per topic.
    pub written: BTreeMap<String, u64>,
    /// Samples that did not decode as the topic's type, per topic.
    pub undecodable: BTreeMap<String, u64>,
    /// Topics never seen on DDS (so not in the bag).
    pub never_seen: Vec<String>,
}

/// The ROS type of a DDS type name: `pkg::msg::dds_::Type_` → `pkg/msg/Type`.
pub fn ros_type_name(dds: &str) -> Option<String> {
    let parts: Vec<&str> = dds.split("::").collect();
    match parts.as_slice() {
        [pkg, kind, "dds_", name] if name.ends_with('_') && name.len() > 1 => {
            Some(format!("{pkg}/{kind}/{}", &name[..name.len() - 1]))
        }
        _ => None,
    }
}

type WriteOp = Box<dyn FnOnce(&mut BagWriter) -> Result<(), bag::BagError> + Send>;

enum Event {
    Message { topic: String, op: WriteOp },
    Undecodable { topic: String },
}

fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

fn bag_qos(q: QosChoice) -> Qos {
    match q {
        QosChoice::Reliable => Qos::default(),
        QosChoice::SensorData => Qos::SENSOR_DATA,
        QosChoice::BestEffort => Qos { reliability: bag::Reliability::BestEffort, ..Qos::default() },
    }
}

/// Subscribes to `topic` as `M` and forwards every sample to the bag task.
fn subscribe_typed<M: RosMessage>(
    node: &mut Node,
    topic: &str,
    qos: QosChoice,
    tx: mpsc::Sender<Event>,
) -> anyhow::Result<tokio::task::JoinHandle<()>> {
    let d = M::DEFINITION;
    let name = Name::parse(topic).map_err(|e| anyhow::anyhow!("topic {topic:?}: {e:?}"))?;
    let t = node.create_topic(&name, MessageTypeName::new(d.package, d.name), &qos.profile(100))?;
    let sub = node.create_subscription::<M>(&t, None)?;
    let topic = topic.to_string();
    let declared = bag_qos(qos);
    Ok(tokio::spawn(async move {
        let t2 = topic.clone();
        let declare: WriteOp = Box::new(move |w: &mut BagWriter| w.add_topic::<M>(&t2, &declared));
        if tx.send(Event::Message { topic: String::new(), op: declare }).await.is_err() {
            return;
        }
        let mut stream = std::pin::pin!(sub.async_stream());
        while let Some(r) = stream.next().await {
            let ev = match r {
                Ok((msg, _)) => {
                    let (t, time) = (topic.clone(), now_ns());
                    Event::Message { topic: topic.clone(), op: Box::new(move |w: &mut BagWriter| w.write(&t, time, &msg)) }
                }
                Err(_) => Event::Undecodable { topic: topic.clone() },
            };
            if tx.send(ev).await.is_err() {
                return;
            }
        }
    }))
}

/// Subscribes to a topic of one of the known types; `Ok(None)` for an unknown type.
fn subscribe(
    node: &mut Node,
    topic: &str,
    ros_type: &str,
    qos: QosChoice,
    tx: &mpsc::Sender<Event>,
) -> anyhow::Result<Option<tokio::task::JoinHandle<()>>> {
    macro_rules! known {
        ($($t:ty),* $(,)?) => {
            $(if ros_type == <$t>::ros_name() {
                return subscribe_typed::<$t>(node, topic, qos, tx.clone()).map(Some);
            })*
        };
    }
    known!(CameraInfo, PointCloud2, ObjectCloud, ObjectCloudArray, Detection3DArray, RefinementStatus, MarkerArray, DiagnosticArray);
    Ok(None)
}

/// Records until a stop condition; the bag is finished in every case.
pub fn record(opts: &RecordOptions) -> anyhow::Result<RecordSummary> {
    anyhow::ensure!(!opts.topics.is_empty(), "name at least one topic to record");
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(record_async(opts))
}

async fn record_async(opts: &RecordOptions) -> anyhow::Result<RecordSummary> {
    // Parse `NAME[:pkg/msg/Type]`, absolute names.
    let mut pending: BTreeMap<String, Option<String>> = BTreeMap::new();
    for t in &opts.topics {
        let (name, ty) = match t.split_once(':') {
            Some((n, ty)) => (n.to_string(), Some(ty.to_string())),
            None => (t.clone(), None),
        };
        let name = if name.starts_with('/') { name } else { format!("/{name}") };
        pending.insert(name, ty);
    }
    let mut writer = BagWriter::create_for(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let env = DdsEnv::from_env()?;
    let context = env.context()?;
    let mut node = context.new_node(NodeName::new("/", "georef_recorder").map_err(|e| anyhow::anyhow!("{e:?}"))?, NodeOptions::new())?;
    let spinner = node.spinner()?;
    let spin = tokio::spawn(async move {
        let _ = spinner.spin().await;
    });
    let (tx, mut rx) = mpsc::channel::<Event>(1000);
    let mut tasks = Vec::new();
    let mut summary = RecordSummary::default();
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    let start = Instant::now();
    let mut total = 0u64;
    let mut discover = tokio::time::interval(Duration::from_millis(100));
    let mut failure: Option<anyhow::Error> = None;
    loop {
        tokio::select! {
            _ = sigterm.recv() => break,
            _ = sigint.recv() => break,
            _ = tokio::time::sleep(opts.duration.map_or(Duration::from_secs(3600), |d| d.saturating_sub(start.elapsed()))),
                if opts.duration.is_some() => break,
            _ = discover.tick(), if !pending.is_empty() => {
                let writers = context.domain_participant().discovered_writers();
                let names: Vec<String> = pending.keys().cloned().collect();
                for name in names {
                    let dds = format!("rt{name}");
                    let ty = pending[&name].clone().or_else(|| {
                        writers.iter().find(|w| w.publication_topic_data.topic_name == dds)
                            .and_then(|w| ros_type_name(&w.publication_topic_data.type_name))
                    });
                    let Some(ty) = ty else { continue };
                    pending.remove(&name);
                    match subscribe(&mut node, &name, &ty, opts.qos, &tx) {
                        Ok(Some(task)) => {
                            tracing::info!("recording {name} ({ty})");
                            tasks.push(task);
                        }
                        Ok(None) => tracing::warn!("{name}: type {ty} has no definition here; not recorded"),
                        Err(e) => tracing::warn!("{name}: cannot subscribe: {e:#}"),
                    }
                }
            }
            ev = rx.recv() => match ev {
                Some(Event::Message { topic, op }) => {
                    if let Err(e) = op(&mut writer) {
                        failure = Some(anyhow::Error::from(e).context("writing the bag"));
                        break;
                    }
                    if !topic.is_empty() {
                        *summary.written.entry(topic).or_default() += 1;
                        total += 1;
                        if opts.max_messages.is_some_and(|m| total >= m) {
                            break;
                        }
                    }
                }
                Some(Event::Undecodable { topic }) => *summary.undecodable.entry(topic).or_default() += 1,
                None => break,
            },
        }
    }
    for t in tasks {
        t.abort();
        let _ = t.await;
    }
    spin.abort();
    let _ = spin.await;
    drop(node);
    // The subscriptions are gone; peers drop them at once (see `goodbye`).
    crate::ros::goodbye::leave(context, &env);
    summary.never_seen = pending.into_keys().collect();
    writer.finish().with_context(|| format!("finishing {}", opts.out.display()))?;
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_type_names() {
        assert_eq!(ros_type_name("vision_msgs::msg::dds_::Detection3DArray_").as_deref(), Some("vision_msgs/msg/Detection3DArray"));
        assert_eq!(ros_type_name("Detection3DArray"), None);
        assert_eq!(ros_type_name("a::msg::dds_::_"), None);
    }
}
