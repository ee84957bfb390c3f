//! `georef bench-node`: end-to-end latency and sustainable frame rate through DDS.
//!
//! Starts `georef node` as a child process (its own DDS participant, as in a real
//! system), publishes synthetic frames (N detections with segmented box clouds) and
//! times publish → `/georef/refined` received:
//! - latency: one frame in flight at a time (p50/p99 over `frames`);
//! - sustainable rate: two frames in flight (policy `all`) for `duration`, so the
//!   node is never idle and never overloaded; the rate is frames refined per second.
//!
//! In tracking mode the objects keep their ids and boxes, detections come every N-th
//! frame only, and the node (parameter `tracking`) refines the others from their tracks.

use crate::geometry::Camera;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::diagnostic_msgs::DiagnosticArray;
use crate::msgs::geometry_msgs::{Point, Pose, PoseWithCovariance, Quaternion, Vector3};
use crate::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use crate::msgs::pointcloud::encode_xyz;
use crate::msgs::sensor_msgs::CameraInfo;
use crate::msgs::std_msgs::Header;
use crate::msgs::vision_msgs::{BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose};
use crate::msgs::RosMessage;
use crate::ros::context::DdsEnv;
use crate::ros::qos::QosChoice;
use crate::ros::stats::percentile;
use anyhow::Context as _;
use rand::{Rng, SeedableRng};
use ros2_client::{MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, Subscription};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Weights for the node (`model_path`).
    pub model: PathBuf,
    /// Detections per frame.
    pub detections: usize,
    /// Observed points per detection cloud.
    pub points: usize,
    /// Frames timed one at a time.
    pub frames: usize,
    /// How long to run two frames in flight.
    pub duration: Duration,
    /// Refinement iterations.
    pub iterations: usize,
    /// Tracking mode with detections on every N-th frame only: the objects stay put
    /// with stable ids, clouds come every frame, and the node tracks between detections.
    pub track_detect_every: Option<u64>,
}

/// The measurements.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// Latency, one frame in flight (ms).
    pub latency_p50_ms: f64,
    /// See `latency_p50_ms`.
    pub latency_p99_ms: f64,
    /// Frames per second refined with two in flight.
    pub sustained_hz: f64,
    /// Latency under that load (ms).
    pub loaded_p50_ms: f64,
    /// See `loaded_p50_ms`.
    pub loaded_p99_ms: f64,
    /// The node's resident memory when the loaded phase began and when it ended (KiB),
    /// to show it stays flat.
    pub rss_kib: (u64, u64),
    /// The node's own latency over the one-in-flight phase, from `/diagnostics` (ms,
    /// p50: a frame's first message in → its outputs handed to DDS); what the
    /// end-to-end latency adds to it is transport, both ways, and the benchmark's side.
    /// `None` if no diagnostics arrived.
    pub in_node_p50_ms: Option<f64>,
    /// The refiner alone on the same frames, each timed right after the node's turn (ms,
    /// p50); `None` without a baseline.
    pub model_alone_p50_ms: Option<f64>,
    /// Median over the frames of (end-to-end latency − the refiner alone on that frame):
    /// what the node and the transport add (ms).
    pub paired_excess_p50_ms: Option<f64>,
}

/// VmRSS of a process, from /proc (0 when unavailable).
pub(crate) fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok()))
        .unwrap_or(0)
}

/// The benchmark's side of DDS: the node's inputs, its refined output and its
/// diagnostics.
pub(crate) struct Rig {
    // Fields drop in this order: the endpoints while their node and participant still
    // run (the other way round, RustDDS logs "Cannot remove Writer GUID …" per endpoint).
    pub(crate) info: Publisher<CameraInfo>,
    pub(crate) clouds: Publisher<ObjectCloudArray>,
    pub(crate) dets: Publisher<Detection3DArray>,
    pub(crate) refined: Subscription<Detection3DArray>,
    pub(crate) diagnostics: Subscription<DiagnosticArray>,
    pub(crate) node: Node,
    // Dropping the node only signals its spinner; the spinner's own endpoints go when its
    // thread ends, which must happen before the participant stops.
    _spinner: JoinOnDrop,
    _context: ros2_client::Context,
}

/// A thread joined when dropped.
struct JoinOnDrop(Option<std::thread::JoinHandle<()>>);

impl Drop for JoinOnDrop {
    fn drop(&mut self) {
        if let Some(t) = self.0.take() {
            let _ = t.join();
        }
    }
}

fn topic<M: RosMessage>(node: &Node, name: &str) -> anyhow::Result<ros2_client::dds::rustdds::Topic> {
    let d = M::DEFINITION;
    let n = Name::parse(name).map_err(|e| anyhow::anyhow!("{name}: {e:?}"))?;
    Ok(node.create_topic(&n, MessageTypeName::new(d.package, d.name), &QosChoice::Reliable.profile(50))?)
}

impl Rig {
    pub(crate) fn new() -> anyhow::Result<Rig> {
        let context = DdsEnv::from_env()?.context()?;
        let mut node = context.new_node(
            NodeName::new("/", "georef_bench").map_err(|e| anyhow::anyhow!("{e:?}"))?,
            NodeOptions::new().enable_rosout(false),
        )?;
        let info = node.create_publisher(&topic::<CameraInfo>(&node, "/camera/camera_info")?, None)?;
        let clouds = node.create_publisher(&topic::<ObjectCloudArray>(&node, "/georef/object_clouds")?, None)?;
        let dets = node.create_publisher(&topic::<Detection3DArray>(&node, "/georef/detections")?, None)?;
        let refined = node.create_subscription(&topic::<Detection3DArray>(&node, "/georef/refined")?, None)?;
        let diagnostics = node.create_subscription(&topic::<DiagnosticArray>(&node, "/diagnostics")?, None)?;
        let spinner = node.spinner()?;
        let spin = std::thread::spawn(move || {
            let _ = futures::executor::block_on(spinner.spin());
        });
        Ok(Rig { node, info, clouds, dets, refined, diagnostics, _spinner: JoinOnDrop(Some(spin)), _context: context })
    }

    /// Waits until the node matches every endpoint, failing early if `child` exits.
    /// Waits on ros2-client's match futures: asking a publisher's subscription count
    /// before its first match makes ros2-client log an error per call.
    pub(crate) fn wait_matched(&self, child: &mut ChildGuard, limit: Duration) -> anyhow::Result<()> {
        let n = &self.node;
        let mut all = Box::pin(futures::future::join4(
            self.info.wait_for_subscription(n),
            self.clouds.wait_for_subscription(n),
            self.dets.wait_for_subscription(n),
            self.refined.wait_for_publisher(n),
        ));
        let rt = tokio::runtime::Builder::new_current_thread().enable_time().build()?;
        let start = Instant::now();
        loop {
            // The timer must be made inside the runtime.
            if rt.block_on(async { tokio::time::timeout(Duration::from_millis(200), all.as_mut()).await }).is_ok() {
                return Ok(());
            }
            if let Ok(Some(status)) = child.0.try_wait() {
                anyhow::bail!("the node exited ({status}) before matching");
            }
            anyhow::ensure!(start.elapsed() < limit, "the node did not match within {limit:?}");
        }
    }
}

/// A frame of `n` detections (all six categories in turn), clouds on the box faces.
/// With `stable`, object `i` has id `obj/i` and the same box in every frame (tracking);
/// without `detect` the detection array is empty.
pub(crate) fn frame(
    stamp: Time,
    n: usize,
    points: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
    stable: bool,
    detect: bool,
) -> (ObjectCloudArray, Detection3DArray) {
    const CLASSES: [&str; 6] = ["bottle", "bowl", "camera", "can", "laptop", "mug"];
    let h = Header { stamp, frame_id: "camera".into() };
    let mut clouds = Vec::with_capacity(n);
    let mut dets = Vec::with_capacity(n);
    for i in 0..n {
        let mut own = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
        let box_rng = if stable { &mut own } else { &mut *rng };
        let c = [0.12 * i as f64 - 0.3, box_rng.random_range(-0.1..0.1), box_rng.random_range(0.5..0.9)];
        let s = [box_rng.random_range(0.06..0.2), box_rng.random_range(0.06..0.2), box_rng.random_range(0.06..0.2)];
        let pts: Vec<nalgebra::Point3<f32>> = (0..points)
            .map(|_| {
                let mut p = [0.0; 3];
                for a in 0..3 {
                    p[a] = rng.random_range(-0.5..0.5) * s[a];
                }
                let axis = rng.random_range(0..3);
                p[axis] = if rng.random_bool(0.5) { 0.5 } else { -0.5 } * s[axis];
                nalgebra::Point3::new((c[0] + p[0]) as f32, (c[1] + p[1]) as f32, (c[2] + p[2]) as f32)
            })
            .collect();
        let id = if stable { format!("obj/{i}") } else { format!("{}.{}/{i}", stamp.sec, stamp.nanosec) };
        let pose = Pose { position: Point { x: c[0], y: c[1], z: c[2] }, orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } };
        clouds.push(ObjectCloud { id: id.clone(), cloud: encode_xyz(h.clone(), &pts) });
        if !detect {
            continue;
        }
        dets.push(Detection3D {
            header: h.clone(),
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis { class_id: CLASSES[i % 6].into(), score: 0.9 },
                pose: PoseWithCovariance { pose, ..PoseWithCovariance::default() },
            }],
            bbox: BoundingBox3D { center: pose, size: Vector3 { x: s[0], y: s[1], z: s[2] } },
            id,
        });
    }
    (ObjectCloudArray { header: h.clone(), clouds }, Detection3DArray { header: h, detections: dets })
}

/// The node under test, stopped (SIGTERM, then SIGKILL after 2 s) when dropped.
pub(crate) struct ChildGuard(pub(crate) Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        // Already stopped (the soak ends it itself): nothing to signal, and `kill` would
        // print "No such process".
        if let Ok(Some(_)) = self.0.try_wait() {
            return;
        }
        let _ = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).stderr(Stdio::null()).status();
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(2) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The frames the benchmark sends, in order: the same options give the same frames.
struct Frames {
    rng: rand_chacha::ChaCha8Rng,
    next_stamp: u64,
    sent: u64,
    detections: usize,
    points: usize,
    track_detect_every: Option<u64>,
}

impl Frames {
    fn new(opts: &BenchOptions) -> Frames {
        Frames {
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(1),
            next_stamp: 10 * 1_000_000_000,
            sent: 0,
            detections: opts.detections,
            points: opts.points,
            track_detect_every: opts.track_detect_every,
        }
    }

    fn next(&mut self) -> (Time, ObjectCloudArray, Detection3DArray) {
        self.next_stamp += 1_000_000;
        let stamp = Time::from_nanos(self.next_stamp);
        let detect = self.track_detect_every.is_none_or(|n| self.sent.is_multiple_of(n.max(1)));
        self.sent += 1;
        let tracking = self.track_detect_every.is_some();
        let (c, d) = frame(stamp, self.detections, self.points, &mut self.rng, tracking, detect);
        (stamp, c, d)
    }
}

/// Frames sent before the timed ones.
const WARM_UP_FRAMES: usize = 2;

/// The one-in-flight phase's frames as the node's pairing hands them to the refiner:
/// what "the model alone" refines, so that the difference to the node's latency is the
/// node's own cost and not another workload.
pub fn latency_phase_inputs(opts: &BenchOptions) -> anyhow::Result<Vec<Vec<crate::refine::Detection>>> {
    let mut source = Frames::new(opts);
    let mut pairer = crate::frame::Pairer::new(4);
    pairer.push_camera_info(&CameraInfo::from_camera(Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: "camera".into() }, &Camera::REAL275));
    let mut out = Vec::with_capacity(opts.frames);
    for i in 0..WARM_UP_FRAMES + opts.frames {
        let (_, c, d) = source.next();
        let mut frames = pairer.push_clouds(c);
        frames.extend(pairer.push_detections(d));
        let frame = frames.pop().context("the benchmark's frame did not pair")?;
        anyhow::ensure!(frame.failures.is_empty(), "the benchmark's frame has failures: {:?}", frame.failures);
        if i >= WARM_UP_FRAMES {
            out.push(frame.detections);
        }
    }
    Ok(out)
}

/// Runs the benchmark.
///
/// `model_alone`, when given, is called with each one-in-flight frame's index right after
/// that frame came back, and times the same frame through the refiner alone (the node
/// idles meanwhile): node and baseline alternate frame by frame, so the machine's drift
/// cancels out of their difference.
pub fn bench(opts: &BenchOptions, mut model_alone: Option<&mut dyn FnMut(usize) -> f64>) -> anyhow::Result<BenchReport> {
    anyhow::ensure!(opts.detections >= 1 && opts.frames >= 2 && opts.points >= 1, "need at least 1 detection, 1 point and 2 frames");
    let exe = std::env::current_exe().context("locating the georef binary")?;
    let child = Command::new(exe)
        .args(["node", "--ros-args", "-p"])
        .arg(format!("model_path:={}", opts.model.display()))
        .args(["-p", "frame_policy:=all", "-p", "queue_depth:=2", "-p"])
        .arg(format!("iterations:={}", opts.iterations))
        .args(["-p", &format!("max_batch:={}", opts.detections.max(1))])
        // Box clouds fit no category prior well: keep every track, the cost is measured.
        .args(if opts.track_detect_every.is_some() { &["-p", "tracking:=true", "-p", "track_min_fit:=0.0"][..] } else { &[][..] })
        .env("RUST_LOG", "warn,rustdds=error,ros2_client=error")
        .stdout(Stdio::null())
        .spawn()
        .context("starting georef node")?;
    let mut child = ChildGuard(child);
    let rig = Rig::new()?;
    rig.wait_matched(&mut child, Duration::from_secs(60))?;
    std::thread::sleep(Duration::from_millis(300));
    rig.info.publish(CameraInfo::from_camera(Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: "camera".into() }, &Camera::REAL275))?;
    std::thread::sleep(Duration::from_millis(200));

    let mut source = Frames::new(opts);
    let mut sent: HashMap<u64, Instant> = HashMap::new();
    let send = |rig: &Rig, sent: &mut HashMap<u64, Instant>, source: &mut Frames| -> anyhow::Result<()> {
        let (stamp, c, d) = source.next();
        sent.insert(stamp.as_nanos(), Instant::now());
        rig.clouds.publish(c)?;
        rig.dets.publish(d)?;
        Ok(())
    };
    // The client blocks on its reader instead of polling it: on two cores, a poll every
    // 200 µs took enough of the node's cores to slow its forward by 5–10 ms a frame,
    // which session 10 counted as the node's own overhead.
    let waiter = tokio::runtime::Builder::new_current_thread().enable_time().build().context("the client's runtime")?;
    let receive = |rig: &Rig, sent: &mut HashMap<u64, Instant>, limit: Duration| -> anyhow::Result<Option<f64>> {
        let deadline = tokio::time::Instant::now() + limit;
        waiter.block_on(async {
            while let Ok(taken) = tokio::time::timeout_at(deadline, rig.refined.async_take()).await {
                let Ok((r, _)) = taken else { continue };
                if let Some(t) = sent.remove(&r.header.stamp.as_nanos()) {
                    return Ok(Some(t.elapsed().as_secs_f64() * 1e3));
                }
            }
            Ok(None)
        })
    };

    // Warm-up, then one frame in flight.
    for _ in 0..WARM_UP_FRAMES {
        send(&rig, &mut sent, &mut source)?;
        receive(&rig, &mut sent, Duration::from_secs(30))?.context("no refined frame within 30 s (warm-up)")?;
    }
    let mut lat = Vec::with_capacity(opts.frames);
    let mut alone = Vec::with_capacity(opts.frames);
    for i in 0..opts.frames {
        send(&rig, &mut sent, &mut source)?;
        lat.push(receive(&rig, &mut sent, Duration::from_secs(30))?.context("a frame got no refined output within 30 s")?);
        if let Some(time) = model_alone.as_mut() {
            alone.push(time(i));
        }
    }

    // The node's diagnostics window now holds the warm-up and the one-in-flight frames:
    // skip the messages already queued, which are older, and wait for the next one.
    let mut diag = std::collections::BTreeMap::new();
    crate::ros::soak::latest_diagnostics(&rig, &mut diag);
    diag.clear();
    let waited = Instant::now();
    while !diag.contains_key("latency_p50_ms") && waited.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(100));
        crate::ros::soak::latest_diagnostics(&rig, &mut diag);
    }
    let in_node_p50_ms = diag.get("latency_p50_ms").and_then(|v| v.parse().ok());

    // Two in flight for `duration`.
    let mut loaded = Vec::new();
    let pid = child.0.id();
    let rss_start = rss_kib(pid);
    let t0 = Instant::now();
    send(&rig, &mut sent, &mut source)?;
    send(&rig, &mut sent, &mut source)?;
    while t0.elapsed() < opts.duration {
        let l = receive(&rig, &mut sent, Duration::from_secs(30))?.context("no refined output within 30 s under load")?;
        loaded.push(l);
        send(&rig, &mut sent, &mut source)?;
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let rss_end = rss_kib(pid);
    drop(child);
    Ok(BenchReport {
        latency_p50_ms: percentile(&lat, 0.5),
        latency_p99_ms: percentile(&lat, 0.99),
        sustained_hz: loaded.len() as f64 / elapsed,
        loaded_p50_ms: percentile(&loaded, 0.5),
        loaded_p99_ms: percentile(&loaded, 0.99),
        rss_kib: (rss_start, rss_end),
        in_node_p50_ms,
        model_alone_p50_ms: (!alone.is_empty()).then(|| percentile(&alone, 0.5)),
        paired_excess_p50_ms: (!alone.is_empty()).then(|| {
            let d: Vec<f64> = lat.iter().zip(&alone).map(|(l, a)| l - a).collect();
            percentile(&d, 0.5)
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_model_alone_refines_the_frames_the_node_is_sent() {
        let opts = BenchOptions {
            model: PathBuf::new(),
            detections: 3,
            points: 50,
            frames: 4,
            duration: Duration::from_secs(1),
            iterations: 4,
            track_detect_every: None,
        };
        let inputs = latency_phase_inputs(&opts).unwrap();
        assert_eq!(inputs.len(), 4);
        // The timed frames come after the warm-up: their ids carry the stamps the
        // benchmark sends them with.
        let mut source = Frames::new(&opts);
        for _ in 0..WARM_UP_FRAMES {
            source.next();
        }
        for dets in &inputs {
            let (_, clouds, msg) = source.next();
            assert_eq!(dets.len(), 3);
            for ((d, m), c) in dets.iter().zip(&msg.detections).zip(&clouds.clouds) {
                assert_eq!(d.id, m.id);
                assert_eq!(d.points.len(), 50);
                assert_eq!(c.id, m.id);
            }
        }
    }
}
