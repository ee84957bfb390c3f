//! The `georef_refiner` node: subscriptions, intake and pairing, worker, publishers,
//! diagnostics and shutdown.
//!
//! Threads: a tokio runtime runs the DDS-facing tasks (the three input streams and the
//! pairing, the parameter services, diagnostics, the discovery watch); one dedicated
//! worker thread runs the refiner. They meet only at the bounded [`FrameQueue`], so a
//! slow network can never stall DDS.

use crate::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::msgs::georef_msgs::{ObjectCloudArray, RefinementStatus};
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::Detection3DArray;
use crate::msgs::visualization_msgs::MarkerArray;
use crate::frame::{frame_outputs, Frame, Pairer};
use crate::track::{TrackPlan, Tracker};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::RosMessage;
use crate::refine::RefineOptions;
use crate::status::StatusCode;
use crate::ros::args::{resolve_topic, RosArgs};
use crate::ros::context::DdsEnv;
use crate::ros::engine::{self, EngineEffects, SharedRefiner};
use crate::ros::graph::{GraphWatch, LocalEndpoint};
use crate::ros::param_server::{ParamServer, SharedParams};
use crate::ros::params::{FramePolicy, ParamTable};
use crate::ros::queue::FrameQueue;
use crate::ros::rosout::Rosout;
use crate::ros::stats::{SequenceGaps, Stats};
use crate::ros::yaml;
use anyhow::Context as _;
use futures::StreamExt;
use ros2_client::{
    Gid, MessageInfo, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher, QosProfile,
};
use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

/// The node's default name.
pub const NODE_NAME: &str = "georef_refiner";

/// The topics, as the node names them before namespace and remapping. Relative, so
/// that a namespace applies; in the root namespace they are the bag layout's topics.
pub mod topic {
    /// Camera intrinsics (sensor_msgs/CameraInfo).
    pub const CAMERA_INFO: &str = "camera/camera_info";
    /// Segmented object clouds (georef_msgs/ObjectCloudArray).
    pub const OBJECT_CLOUDS: &str = "georef/object_clouds";
    /// Initial detections (vision_msgs/Detection3DArray).
    pub const DETECTIONS: &str = "georef/detections";
    /// Refined detections (vision_msgs/Detection3DArray).
    pub const REFINED: &str = "georef/refined";
    /// One georef_msgs/RefinementStatus per detection.
    pub const STATUS: &str = "georef/status";
    /// Refined boxes (visualization_msgs/MarkerArray).
    pub const MARKERS: &str = "georef/markers";
    /// diagnostic_msgs/DiagnosticArray, absolute as every ROS node's.
    pub const DIAGNOSTICS: &str = "/diagnostics";
}

/// How the node was started.
#[derive(Debug, Clone, Default)]
pub struct NodeSetup {
    /// A params file (`--params`), loaded before `--params-file` files and `-p` overrides.
    pub params_file: Option<PathBuf>,
    /// Remapping, namespace, node name and parameter overrides.
    pub ros_args: RosArgs,
}

/// The fully resolved topic names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicNames {
    /// Input: camera_info.
    pub camera_info: String,
    /// Input: object clouds.
    pub object_clouds: String,
    /// Input: detections.
    pub detections: String,
    /// Output: refined detections.
    pub refined: String,
    /// Output: statuses.
    pub status: String,
    /// Output: markers.
    pub markers: String,
    /// Output: diagnostics.
    pub diagnostics: String,
}

impl TopicNames {
    /// Resolves every topic against namespace, node name and remaps.
    pub fn resolve(namespace: &str, node: &str, remaps: &[(String, String)]) -> TopicNames {
        let r = |n: &str| resolve_topic(n, namespace, node, remaps);
        TopicNames {
            camera_info: r(topic::CAMERA_INFO),
            object_clouds: r(topic::OBJECT_CLOUDS),
            detections: r(topic::DETECTIONS),
            refined: r(topic::REFINED),
            status: r(topic::STATUS),
            markers: r(topic::MARKERS),
            diagnostics: r(topic::DIAGNOSTICS),
        }
    }
}

/// Builds the parameter table of a setup: defaults, then files, then `-p` overrides.
pub fn parameters(setup: &NodeSetup, fq_name: &str) -> anyhow::Result<ParamTable> {
    let mut table = ParamTable::new();
    let files = setup.params_file.iter().chain(&setup.ros_args.params_files);
    for file in files {
        table.apply_file(file, fq_name).map_err(anyhow::Error::msg).context("loading the params file")?;
    }
    for (name, text) in &setup.ros_args.params {
        let value = yaml::parse_value(text).map_err(|e| anyhow::anyhow!("-p {name}:={text}: {e}"))?;
        table.set_initial(name, value).map_err(|e| anyhow::anyhow!("-p {name}:={text}: {e}"))?;
    }
    Ok(table)
}

/// The node's publishers, shared by the intake (timeouts) and the worker.
struct Outputs {
    refined: Publisher<Detection3DArray>,
    status: Publisher<RefinementStatus>,
    markers: Publisher<MarkerArray>,
}

impl Outputs {
    fn statuses(&self, statuses: Vec<RefinementStatus>, stats: &Stats) {
        for s in statuses {
            let code = s.status_code().unwrap_or(StatusCode::Internal);
            stats.outcome(code);
            log_failure(code, &s.reason);
            if let Err(e) = self.status.publish(s) {
                tracing::warn!("cannot publish a status: {e:?}");
            }
        }
    }
}

/// One warning per failure code, repeats summarised by the log policy
/// ([`crate::ros::logging`]); the reason is a `detail`, so differing reasons do not
/// defeat the summary. Drops and timeouts are logged per frame instead.
fn log_failure(code: StatusCode, reason: &str) {
    if !matches!(code, StatusCode::Ok | StatusCode::Dropped | StatusCode::Timeout) {
        tracing::warn!(detail = %reason, "a detection failed: {}", code.name());
    }
}

fn make_topic<M: RosMessage>(node: &Node, name: &str, qos: &QosProfile) -> anyhow::Result<ros2_client::dds::rustdds::Topic> {
    let def = M::DEFINITION;
    let ros_name = Name::parse(name).map_err(|e| anyhow::anyhow!("topic name {name:?}: {e:?}"))?;
    node.create_topic(&ros_name, MessageTypeName::new(def.package, def.name), qos)
        .with_context(|| format!("creating topic {name}"))
}

/// Runs the node until SIGINT or SIGTERM.
pub fn run(setup: NodeSetup) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("georef-dds")
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(run_async(setup))?;
    // The worker may still be inside a long batch; do not wait for it at exit.
    runtime.shutdown_timeout(Duration::from_millis(100));
    Ok(())
}

async fn run_async(setup: NodeSetup) -> anyhow::Result<()> {
    let name = setup.ros_args.node_name.clone().unwrap_or_else(|| NODE_NAME.to_string());
    let namespace = setup.ros_args.namespace.clone().unwrap_or_else(|| "/".to_string());
    let node_name = NodeName::new(&namespace, &name).map_err(|e| anyhow::anyhow!("node name {namespace}/{name}: {e:?}"))?;
    let fq_name = node_name.fully_qualified_name();
    let mut table = parameters(&setup, &fq_name)?;
    let settings = table.settings();

    let refiner = tokio::task::spawn_blocking({
        let s = settings.clone();
        move || engine::build(&s)
    })
    .await?
    .map_err(anyhow::Error::msg)
    .context("loading the refiner")?;
    if refiner.num_points() != settings.num_points {
        anyhow::bail!(
            "num_points = {} but {} takes {} points; set num_points to {}",
            settings.num_points,
            settings.model_path.display(),
            refiner.num_points(),
            refiner.num_points()
        );
    }
    table.set_initial("num_points", ParameterValue::Integer(refiner.num_points() as i64)).map_err(anyhow::Error::msg)?;
    let refiner: SharedRefiner = Arc::new(RwLock::new(refiner));
    let params = SharedParams::new(table);

    let env = DdsEnv::from_env()?;
    let context = env.context()?;
    // Our own /rosout writer (ros2-client's carries nothing the node logs), and no
    // ros2-client spinner: its /clock reader has the wrong type (see graph_task below).
    let mut node = context
        .new_node(node_name, NodeOptions::new().enable_rosout(false).start_parameter_services(false))
        .context("creating the ROS 2 node")?;
    let rosout = Rosout::start(&mut node, &context, &fq_name)?;
    let topics = TopicNames::resolve(&namespace, &name, &setup.ros_args.remaps);
    tracing::info!(
        "node {fq_name} on domain {} ({:?}); inputs {}, {}, {}; outputs {}, {}, {}",
        env.domain_id, env.range, topics.camera_info, topics.object_clouds, topics.detections,
        topics.refined, topics.status, topics.markers
    );

    // The intake drains the readers at once, so their history only absorbs bursts;
    // statuses come one per detection, so their writer keeps more of them.
    let in_qos = settings.input_qos.profile(50);
    let out_qos = settings.output_qos.profile(20);
    let status_qos = settings.output_qos.profile(500);
    let sub_info = node.create_subscription::<CameraInfo>(&make_topic::<CameraInfo>(&node, &topics.camera_info, &in_qos)?, None)?;
    let sub_clouds =
        node.create_subscription::<ObjectCloudArray>(&make_topic::<ObjectCloudArray>(&node, &topics.object_clouds, &in_qos)?, None)?;
    let sub_dets =
        node.create_subscription::<Detection3DArray>(&make_topic::<Detection3DArray>(&node, &topics.detections, &in_qos)?, None)?;
    let outputs = Arc::new(Outputs {
        refined: node.create_publisher(&make_topic::<Detection3DArray>(&node, &topics.refined, &out_qos)?, None)?,
        status: node.create_publisher(&make_topic::<RefinementStatus>(&node, &topics.status, &status_qos)?, None)?,
        markers: node.create_publisher(&make_topic::<MarkerArray>(&node, &topics.markers, &out_qos)?, None)?,
    });
    let diag_qos = crate::ros::qos::QosChoice::Reliable.profile(10);
    let diagnostics: Publisher<DiagnosticArray> =
        node.create_publisher(&make_topic::<DiagnosticArray>(&node, &topics.diagnostics, &diag_qos)?, None)?;
    let param_server = ParamServer::new(&mut node, &context.get_parameter_events_topic())?;
    let locals = vec![
        local::<CameraInfo>(sub_info.guid(), &topics.camera_info, "publishers")?,
        local::<ObjectCloudArray>(sub_clouds.guid(), &topics.object_clouds, "publishers")?,
        local::<Detection3DArray>(sub_dets.guid(), &topics.detections, "publishers")?,
        local::<Detection3DArray>(outputs.refined.guid(), &topics.refined, "subscribers")?,
        local::<RefinementStatus>(outputs.status.guid(), &topics.status, "subscribers")?,
        local::<MarkerArray>(outputs.markers.guid(), &topics.markers, "subscribers")?,
    ];

    let stats = Arc::new(Stats::default());
    let queue: Arc<FrameQueue<Pending>> = Arc::new(FrameQueue::default());

    // Matches and type checks from the participant's discovery events: this task is
    // the events' only reader, in place of ros2-client's spinner (which would also
    // create a `/clock` reader typed builtin_interfaces/msg/Time for a sim time the
    // node does not use).
    let graph_task = tokio::spawn(watch_graph(context.domain_participant(), locals));
    let effects = Arc::new(EngineEffects { refiner: refiner.clone() });
    let param_task = tokio::spawn(param_server.serve(params.clone(), effects));
    let diag_task = tokio::spawn(diagnostics_loop(diagnostics, params.clone(), stats.clone(), fq_name.clone()));
    let (worker_done_tx, worker_done) = tokio::sync::oneshot::channel::<()>();
    let worker = {
        let (queue, params, refiner, outputs, stats) = (queue.clone(), params.clone(), refiner.clone(), outputs.clone(), stats.clone());
        std::thread::Builder::new().name("georef-worker".into()).spawn(move || {
            worker_loop(&queue, &params, &refiner, &outputs, &stats);
            let _ = worker_done_tx.send(());
        })?
    };

    let mut intake = Box::pin(intake_loop(&sub_info, &sub_clouds, &sub_dets, &queue, &params, &outputs, &stats));
    let mut sigterm = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut sigint = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    tokio::select! {
        _ = &mut intake => {}
        _ = sigint.recv() => tracing::info!("SIGINT: shutting down"),
        _ = sigterm.recv() => tracing::info!("SIGTERM: shutting down"),
    }
    // Frames still waiting are dropped; the frame being refined may finish.
    let waiting = queue.drain();
    queue.close();
    if !waiting.is_empty() {
        tracing::info!("{} queued frames discarded at shutdown", waiting.len());
    }
    if tokio::time::timeout(Duration::from_millis(600), worker_done).await.is_ok() {
        let _ = worker.join();
    } else {
        tracing::warn!("the worker is still refining; exiting without it");
    }
    // Every endpoint goes before the participant: RustDDS announces an endpoint's
    // removal only while its event loop runs, and stops that loop when the last
    // participant handle drops; peers would otherwise keep our endpoints until our
    // lease expires.
    for task in [param_task, diag_task, graph_task] {
        task.abort();
        let _ = task.await;
    }
    drop(intake);
    // Subscribers that acknowledged the last outputs but have not taken them yet lose
    // them once the writers go (RustDDS readers do; see `ros::play::DEFAULT_LINGER`).
    tokio::time::sleep(OUTPUT_LINGER).await;
    drop((sub_info, sub_clouds, sub_dets, outputs));
    rosout.stop();
    // Also sends the participant's node list without this node.
    drop(node);
    // Discovery sends the removals from its own thread; give it a moment before the
    // participant stops (see launch_notes.md, "Shutdown").
    tokio::time::sleep(SHUTDOWN_FLUSH).await;
    crate::ros::goodbye::leave(context, &env);
    Ok(())
}

/// How long the participant outlives the node's endpoints at shutdown, so that their
/// removals (SEDP disposes, the updated `ros_discovery_info`) reach the wire.
const SHUTDOWN_FLUSH: Duration = Duration::from_millis(250);

/// How long the output writers outlive the worker at shutdown.
const OUTPUT_LINGER: Duration = Duration::from_millis(250);

/// A local endpoint for the [`GraphWatch`], with the RIHS01 hash of its type.
fn local<M: RosMessage>(guid: rustdds::GUID, topic: &str, peers: &'static str) -> anyhow::Result<LocalEndpoint> {
    let type_hash = crate::msgs::type_hash::rihs01(M::DEFINITION).with_context(|| format!("type hash of {}", M::ros_name()))?;
    Ok(LocalEndpoint { guid, topic: topic.to_string(), type_name: M::dds_type_name(), type_hash, peers })
}

/// Feeds the participant's discovery events to a [`GraphWatch`] and logs what it says:
/// DDS discovery is not symmetric (a peer may see us before we see it), so "matched"
/// here is the node's own side, the one that decides whether a sample reaches us or them.
async fn watch_graph(participant: rustdds::DomainParticipant, locals: Vec<LocalEndpoint>) {
    use rustdds::StatusEvented as _;
    let listener = participant.status_listener();
    let mut events = std::pin::pin!(listener.as_async_status_stream());
    let mut watch = GraphWatch::new(locals);
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    loop {
        tokio::select! {
            e = events.next() => match e {
                Some(e) => watch.event(&e),
                None => return,
            },
            _ = tick.tick() => {
                let (warnings, changes) = watch.report();
                for w in warnings {
                    tracing::warn!("{w}");
                }
                for c in changes {
                    tracing::info!("{c}");
                }
            }
        }
    }
}

/// A paired frame on its way to the worker, with the time its first message arrived.
struct Pending {
    frame: Frame,
    first_arrival: Instant,
}

/// Most incomplete frames the pairer holds; beyond it the oldest times out.
const MAX_INCOMPLETE: usize = 64;

/// Whether a frame out of the pairer is a paired frame (to refine and publish) rather
/// than the remains of an incomplete one (timed out, evicted or superseded).
fn is_paired(f: &Frame) -> bool {
    !f.detections.is_empty() || f.failures.is_empty() || f.failures.iter().any(|x| x.code != StatusCode::Timeout)
}

/// The node's inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum InputTopic {
    CameraInfo,
    ObjectClouds,
    Detections,
}

impl InputTopic {
    fn name(self) -> &'static str {
        match self {
            InputTopic::CameraInfo => "camera_info",
            InputTopic::ObjectClouds => "object_clouds",
            InputTopic::Detections => "detections",
        }
    }
}

/// The sequence-number gaps of each input topic (samples DDS never delivered).
#[derive(Default)]
struct InputGaps([SequenceGaps<Gid>; 3]);

impl InputGaps {
    fn of(&mut self, topic: InputTopic) -> &mut SequenceGaps<Gid> {
        &mut self.0[topic as usize]
    }

    fn delivered(&mut self, topic: InputTopic, info: &MessageInfo) -> u64 {
        self.of(topic).delivered(info.publisher_gid(), info.sequence_number())
    }
}

/// What one turn of the intake took in.
enum Input {
    CameraInfo(CameraInfo, MessageInfo),
    Clouds(ObjectCloudArray, MessageInfo),
    Detections(Detection3DArray, MessageInfo),
    Rejected(InputTopic, ros2_client::ReadError),
    Tick,
}

/// Drains the three input streams into the pairer; hands paired frames to the queue
/// and publishes the statuses of incomplete ones. Returns only if a stream ends.
async fn intake_loop(
    sub_info: &ros2_client::Subscription<CameraInfo>,
    sub_clouds: &ros2_client::Subscription<ObjectCloudArray>,
    sub_dets: &ros2_client::Subscription<Detection3DArray>,
    queue: &FrameQueue<Pending>,
    params: &SharedParams,
    outputs: &Outputs,
    stats: &Stats,
) {
    let mut infos = std::pin::pin!(sub_info.async_stream());
    let mut clouds = std::pin::pin!(sub_clouds.async_stream());
    let mut dets = std::pin::pin!(sub_dets.async_stream());
    let mut pairer = Pairer::new(MAX_INCOMPLETE);
    let mut gaps = InputGaps::default();
    // The pairer's clock: arrival times as durations since the intake started.
    let epoch = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let input = tokio::select! {
            m = infos.next() => match m {
                Some(Ok((msg, info))) => Input::CameraInfo(msg, info),
                Some(Err(e)) => Input::Rejected(InputTopic::CameraInfo, e),
                None => return,
            },
            m = clouds.next() => match m {
                Some(Ok((msg, info))) => Input::Clouds(msg, info),
                Some(Err(e)) => Input::Rejected(InputTopic::ObjectClouds, e),
                None => return,
            },
            m = dets.next() => match m {
                Some(Ok((msg, info))) => Input::Detections(msg, info),
                Some(Err(e)) => Input::Rejected(InputTopic::Detections, e),
                None => return,
            },
            _ = tick.tick() => Input::Tick,
        };
        // Everything from here to the queue is synchronous and timed: this is how long
        // the sample holds up the intake (`intake_max_ms`).
        let started = Instant::now();
        let now = started.duration_since(epoch);
        let first_arrival = |pairer: &Pairer, stamp: &Time| pairer.waiting_since(stamp).map_or(started, |d| epoch + d);
        let (frames, lost, paired_stamp) = match input {
            Input::CameraInfo(msg, info) => {
                // Frames held for the first camera_info: their latency starts now.
                let held = pairer.push_camera_info(&msg);
                (held, Some(gaps.delivered(InputTopic::CameraInfo, &info)), None)
            }
            Input::Clouds(msg, info) => {
                let lost = gaps.delivered(InputTopic::ObjectClouds, &info);
                let stamp = msg.header.stamp;
                let first = first_arrival(&pairer, &stamp);
                (pairer.push_clouds_at(msg, now), Some(lost), Some((stamp, first)))
            }
            Input::Detections(msg, info) => {
                let lost = gaps.delivered(InputTopic::Detections, &info);
                let stamp = msg.header.stamp;
                let first = first_arrival(&pairer, &stamp);
                (pairer.push_detections_at(msg, now), Some(lost), Some((stamp, first)))
            }
            Input::Rejected(topic, e) => {
                gaps.of(topic).rejected();
                reject(topic.name(), &e, stats);
                (Vec::new(), Some(0), None)
            }
            Input::Tick => (pairer.expire(now.saturating_sub(params.settings().pair_timeout)), None, None),
        };
        let settings = params.settings();
        let mut paired = Vec::new();
        for frame in frames {
            if !is_paired(&frame) {
                stats.frame_timed_out();
                tracing::warn!(
                    detail = %frame.failures.first().map_or("", |f| f.reason.as_str()),
                    "incomplete frames timed out (pair_timeout_ms {})",
                    settings.pair_timeout.as_millis()
                );
                outputs.statuses(frame_outputs(&frame, &[], Duration::ZERO).statuses, stats);
                continue;
            }
            stats.frame_paired();
            let first_arrival = match paired_stamp {
                Some((stamp, first)) if stamp == frame.header.stamp => first,
                _ => started,
            };
            paired.push(Pending { frame, first_arrival });
        }
        if settings.frame_policy == FramePolicy::Latest {
            for pending in paired.drain(..) {
                for old in queue.push_latest(pending, settings.queue_depth) {
                    drop_frame(old, outputs, stats);
                }
            }
        }
        match lost {
            Some(lost) => stats.sample(started.elapsed(), lost),
            None => stats.intake_busy(started.elapsed()),
        }
        // Under `all` the intake waits for the worker on purpose: not a stall.
        for pending in paired {
            queue.push_wait(pending, settings.queue_depth).await;
        }
        stats.set_queue_depth(queue.len());
    }
}

fn reject(what: &str, e: &ros2_client::ReadError, stats: &Stats) {
    stats.message_rejected();
    tracing::warn!(detail = ?e, "undecodable {what} message");
}

/// Reports every detection of an evicted frame as dropped (its own failures keep their codes).
fn drop_frame(p: Pending, outputs: &Outputs, stats: &Stats) {
    stats.frame_dropped();
    let reason = "dropped: a newer frame arrived while the worker was busy (frame_policy latest)";
    tracing::warn!("frames dropped: the worker is busy and frame_policy is latest (counts in /diagnostics)");
    let frame = p.frame.into_failed(StatusCode::Dropped, reason);
    outputs.statuses(frame_outputs(&frame, &[], Duration::ZERO).statuses, stats);
}

/// Takes frames off the queue and refines them, until the queue is closed.
fn worker_loop(queue: &FrameQueue<Pending>, params: &SharedParams, refiner: &SharedRefiner, outputs: &Outputs, stats: &Stats) {
    // Frames reach the worker in the order they were paired, as `georef replay` sees them.
    let mut tracker = Tracker::new(params.settings().tracker);
    while let Some(mut p) = queue.pop_blocking() {
        stats.set_queue_depth(queue.len());
        let settings = params.settings();
        let options = RefineOptions { iterations: settings.iterations, seed: settings.seed, first_step: 1 };
        let started = Instant::now();
        tracker.set_config(settings.tracker);
        let plan = if settings.tracking {
            tracker.seed(&mut p.frame)
        } else {
            tracker.clear();
            TrackPlan::default()
        };
        let mut results = Vec::new();
        if let Some(camera) = &p.frame.camera {
            let r = refiner.read().unwrap_or_else(|e| e.into_inner());
            results = tracker.refine(&*r, camera, &p.frame.detections, &plan, &options, settings.max_batch);
        }
        if settings.tracking {
            tracker.update(&p.frame, &plan, &mut results);
        }
        let mut out = frame_outputs(&p.frame, &results, started.elapsed());
        Tracker::annotate(&plan, &mut out);
        tracing::debug!(
            "frame {}.{:09}: {} refined, {} statuses in {:.1} ms",
            p.frame.header.stamp.sec,
            p.frame.header.stamp.nanosec,
            out.refined.detections.len(),
            out.statuses.len(),
            started.elapsed().as_secs_f64() * 1e3
        );
        if let Err(e) = outputs.refined.publish(out.refined) {
            tracing::warn!("cannot publish refined detections: {e:?}");
        }
        if let Err(e) = outputs.markers.publish(out.markers) {
            tracing::warn!("cannot publish markers: {e:?}");
        }
        outputs.statuses(out.statuses, stats);
        stats.frame_done(p.first_arrival.elapsed());
    }
}

/// Publishes `/diagnostics` every `diagnostics_period`.
async fn diagnostics_loop(publisher: Publisher<DiagnosticArray>, params: Arc<SharedParams>, stats: Arc<Stats>, fq_name: String) {
    let mut last_drops = 0;
    loop {
        tokio::time::sleep(params.settings().diagnostics_period).await;
        let settings = params.settings();
        let snap = stats.snapshot();
        let dropping = snap.frames_dropped > last_drops;
        last_drops = snap.frames_dropped;
        let (level, message) = if dropping {
            (1u8, format!("overloaded: dropping frames ({} so far)", snap.frames_dropped))
        } else {
            (0u8, format!("refining at {:.1} Hz", snap.rate_hz))
        };
        let mut values: Vec<KeyValue> = snap.key_values().into_iter().map(|(key, value)| KeyValue { key, value }).collect();
        values.push(KeyValue { key: "iterations".into(), value: settings.iterations.to_string() });
        values.push(KeyValue { key: "frame_policy".into(), value: settings.frame_policy.name().into() });
        let msg = DiagnosticArray {
            header: Header { stamp: now_stamp(), frame_id: String::new() },
            status: vec![DiagnosticStatus {
                level,
                name: format!("{}: refinement", fq_name.trim_start_matches('/')),
                message,
                hardware_id: "cpu".into(),
                values,
            }],
        };
        if let Err(e) = publisher.publish(msg) {
            tracing::warn!("cannot publish diagnostics: {e:?}");
        }
    }
}

fn now_stamp() -> crate::msgs::builtin_interfaces::Time {
    let ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
    crate::msgs::builtin_interfaces::Time::from_nanos(ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_follow_namespace_and_remaps() {
        let t = TopicNames::resolve("/", NODE_NAME, &[]);
        assert_eq!(t.camera_info, "/camera/camera_info");
        assert_eq!(t.object_clouds, "/georef/object_clouds");
        assert_eq!(t.refined, "/georef/refined");
        assert_eq!(t.diagnostics, "/diagnostics");
        let t = TopicNames::resolve("/robot", NODE_NAME, &[("georef/detections".into(), "/det".into())]);
        assert_eq!(t.camera_info, "/robot/camera/camera_info");
        assert_eq!(t.detections, "/det");
        assert_eq!(t.diagnostics, "/diagnostics");
    }

    fn frame(codes: &[StatusCode], detections: usize) -> Frame {
        let det = crate::refine::Detection {
            id: "d".into(),
            class: "mug".into(),
            initial: crate::geometry::PoseEstimate {
                rotation: nalgebra::Matrix3::identity(),
                translation: nalgebra::Vector3::new(0.0, 0.0, 1.0),
                size: nalgebra::Vector3::new(0.1, 0.1, 0.1),
            },
            points: vec![],
        };
        Frame {
            header: Header::default(),
            camera: None,
            detections: vec![det; detections],
            scores: vec![1.0; detections],
            failures: codes
                .iter()
                .map(|c| crate::frame::Failure { id: "x".into(), class: String::new(), code: *c, reason: "r".into() })
                .collect(),
            unmatched_clouds: None,
        }
    }

    #[test]
    fn paired_frames_are_told_from_the_remains_of_incomplete_ones() {
        assert!(is_paired(&frame(&[], 2)));
        assert!(is_paired(&frame(&[], 0)), "an empty but complete frame still gets its (empty) outputs");
        assert!(is_paired(&frame(&[StatusCode::NoCloud], 0)));
        assert!(is_paired(&frame(&[StatusCode::Timeout], 1)));
        assert!(!is_paired(&frame(&[StatusCode::Timeout, StatusCode::Timeout], 0)));
    }

    #[test]
    fn parameters_layer_file_then_overrides() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.yaml");
        std::fs::write(&f, "georef_refiner:\n  ros__parameters:\n    iterations: 3\n    max_batch: 4\n").unwrap();
        let setup = NodeSetup {
            params_file: Some(f),
            ros_args: RosArgs::parse(["-p", "iterations:=2"]).unwrap(),
        };
        let s = parameters(&setup, "/georef_refiner").unwrap().settings();
        assert_eq!((s.iterations, s.max_batch), (2, 4));
        let bad = NodeSetup { params_file: None, ros_args: RosArgs::parse(["-p", "iterations:=20"]).unwrap() };
        assert!(parameters(&bad, "/georef_refiner").unwrap_err().to_string().contains("outside"));
    }
}
