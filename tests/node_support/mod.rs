//! Shared by the node tests: private network namespaces and child processes.
#![allow(dead_code)] // each test file uses a different part

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Starts `georef node` with the shipped parameters, a random-weights model written to
/// `dir` and `params` (`NAME:=VALUE`) on top, logging to `dir/node.log`; returns once
/// it subscribes its inputs.
pub fn start_node_with_random_model(dir: &Path, params: &[&str]) -> (ChildGuard, PathBuf) {
    let model_arg = format!("model_path:={}", random_model(dir).display());
    let log = dir.join("node.log");
    let mut args = vec!["node", "--params", "config/georef.yaml", "--ros-args", "-p", &model_arg];
    for p in params {
        args.extend(["-p", p]);
    }
    let node = ChildGuard::georef(&args, &log);
    assert!(wait_for_log(&log, "inputs /camera/camera_info", Duration::from_secs(30)), "{}", std::fs::read_to_string(&log).unwrap());
    (node, log)
}

/// The `georef` binary under test.
pub fn georef_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_georef"))
}

/// The crate root.
pub fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Inside the namespace, returns `true` and the test body runs. Outside, re-runs this
/// one test (by exact name) under `unshare -n` with multicast loopback, asserts that
/// it passed, and returns `false` so the caller returns.
pub fn enter_netns(test_name: &str) -> bool {
    if std::env::var_os("GEOREF_IN_NETNS").is_some() {
        return true;
    }
    let exe = std::env::current_exe().expect("test executable path");
    let out = Command::new(root().join("tests/netns.sh"))
        .arg(exe)
        .args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .output()
        .expect("running tests/netns.sh (needs unshare and root)");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "test {test_name} failed inside its network namespace:\n{text}");
    assert!(text.contains("1 passed"), "test {test_name} did not run inside the namespace:\n{text}");
    false
}

/// A child process killed when dropped (so a failing test leaves nothing behind).
pub struct ChildGuard(pub Option<Child>);

impl ChildGuard {
    /// Starts `georef <args>` with stderr captured in `log`.
    pub fn georef(args: &[&str], log: &Path) -> ChildGuard {
        Self::georef_env(args, &[], log)
    }

    /// Like [`ChildGuard::georef`] with extra environment variables.
    pub fn georef_env(args: &[&str], env: &[(&str, &str)], log: &Path) -> ChildGuard {
        let err = std::fs::File::create(log).expect("log file");
        let child = Command::new(georef_bin())
            .args(args)
            .current_dir(root())
            .env("RUST_LOG", "info,rustdds=warn,ros2_client=warn")
            .envs(env.iter().copied())
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("starting georef");
        ChildGuard(Some(child))
    }

    /// Sends a signal and waits up to `limit` for the exit; returns the exit code and
    /// how long it took.
    pub fn signal_and_wait(&mut self, signal: &str, limit: Duration) -> (Option<i32>, Duration) {
        let child = self.0.as_mut().expect("child still running");
        let start = Instant::now();
        let _ = Command::new("kill").args([&format!("-{signal}"), &child.id().to_string()]).status();
        loop {
            if let Ok(Some(status)) = child.try_wait() {
                self.0 = None;
                return (status.code(), start.elapsed());
            }
            if start.elapsed() > limit {
                return (None, start.elapsed());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits for a normal exit within `limit`.
    pub fn wait(&mut self, limit: Duration) -> Option<i32> {
        let child = self.0.as_mut()?;
        let start = Instant::now();
        while start.elapsed() < limit {
            if let Ok(Some(status)) = child.try_wait() {
                self.0 = None;
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits until `log` contains `needle` (bounded).
pub fn wait_for_log(log: &Path, needle: &str, limit: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if std::fs::read_to_string(log).is_ok_and(|s| s.contains(needle)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// `georef replay INPUT --out OUT --model MODEL EXTRA…`, which must succeed: the
/// reference the node's outputs are compared with.
pub fn replay(input: &Path, out: &Path, model: &Path, extra: &[&str]) {
    let o = Command::new(georef_bin())
        .current_dir(root())
        .arg("replay")
        .arg(input)
        .arg("--out")
        .arg(out)
        .arg("--model")
        .arg(model)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
}

/// A detection's key in a bag's outputs: (header stamp in ns, detection id).
pub type OutputKey = (u64, String);

/// What a bag holds on the output topics, by detection.
pub struct BagOutputs {
    /// Refined pose by detection: position, orientation quaternion (x, y, z, w), size.
    pub refined: std::collections::BTreeMap<OutputKey, [f64; 10]>,
    /// The status of every detection.
    pub statuses: std::collections::BTreeMap<OutputKey, georef::msgs::georef_msgs::RefinementStatus>,
}

impl BagOutputs {
    /// Reads `/georef/refined` and `/georef/status` of a bag.
    pub fn read(path: &Path) -> BagOutputs {
        use georef::msgs::vision_msgs::Detection3DArray;
        let mut out = BagOutputs { refined: Default::default(), statuses: Default::default() };
        for m in georef::bag::BagReader::open(path).unwrap() {
            let m = m.unwrap();
            match m.topic() {
                "/georef/refined" => {
                    let a: Detection3DArray = m.decode().unwrap();
                    for d in a.detections {
                        let (p, s) = (d.results[0].pose.pose, d.bbox.size);
                        let (q, t) = (p.orientation, p.position);
                        let v = [t.x, t.y, t.z, q.x, q.y, q.z, q.w, s.x, s.y, s.z];
                        out.refined.insert((a.header.stamp.as_nanos(), d.id), v);
                    }
                }
                "/georef/status" => {
                    let s: georef::msgs::georef_msgs::RefinementStatus = m.decode().unwrap();
                    out.statuses.insert((s.header.stamp.as_nanos(), s.id.clone()), s);
                }
                _ => {}
            }
        }
        out
    }

    /// Asserts the same detections refined to the same poses (to 1e-9) as in `want`.
    pub fn assert_same_poses(&self, want: &BagOutputs) {
        assert_eq!(self.refined.keys().collect::<Vec<_>>(), want.refined.keys().collect::<Vec<_>>());
        for (k, w) in &want.refined {
            let got = &self.refined[k];
            for (a, b) in got.iter().zip(w) {
                assert!((a - b).abs() <= 1e-9, "{k:?}: node {got:?} vs replay {w:?}");
            }
        }
    }
}

/// Writes random compact GeoReF weights (and the config JSON beside them) into `dir`:
/// the node and replay give the same results with any weights, so tests need no
/// trained model. The depth factor of the translation head is centred on 1 (its
/// output bias), so that random steps keep objects in front of the camera.
pub fn random_model(dir: &Path) -> PathBuf {
    use georef::model::{Config, GeoRef};
    let cfg = Config::compact();
    let path = dir.join("random_compact.safetensors");
    let device = candle_core::Device::Cpu;
    let varmap = candle_nn::VarMap::new();
    GeoRef::from_varmap(&cfg, &varmap, &device).expect("random network");
    {
        let data = varmap.data().lock().unwrap();
        let bias = data.get("ts_head.head_t.conv_p.bias").expect("translation head bias");
        bias.set(&candle_core::Tensor::ones(bias.shape(), candle_core::DType::F32, &device).unwrap()).unwrap();
    }
    varmap.save(&path).expect("saving random weights");
    cfg.save(&Config::path_beside(&path)).expect("saving the config");
    path
}

use georef::geometry::Camera;
use georef::msgs::builtin_interfaces::Time;
use georef::msgs::diagnostic_msgs::DiagnosticArray;
use georef::msgs::geometry_msgs::{Point, Pose, PoseWithCovariance, Quaternion, Vector3};
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray, RefinementStatus};
use georef::msgs::pointcloud::encode_xyz;
use georef::msgs::sensor_msgs::{CameraInfo, PointCloud2};
use georef::msgs::std_msgs::Header;
use georef::msgs::vision_msgs::{BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose};
use georef::msgs::RosMessage;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParametersRequest, GetParametersResponse, SetParametersRequest,
    SetParametersResponse,
};
use ros2_client::service::Client;
use ros2_client::{
    MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher, ServiceMapping, ServiceTypeName, Subscription,
};

/// A header with stamp `sec`.`nanosec` in frame `camera`.
pub fn header(sec: i32, nanosec: u32) -> Header {
    Header { stamp: Time { sec, nanosec }, frame_id: "camera".into() }
}

/// Points on the faces of an axis-aligned box.
pub fn box_points(center: [f64; 3], size: [f64; 3], n: usize, seed: u64) -> Vec<nalgebra::Point3<f32>> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let mut p = [0.0f64; 3];
            for a in 0..3 {
                p[a] = rng.random_range(-0.5..0.5) * size[a];
            }
            let axis = rng.random_range(0..3);
            p[axis] = if rng.random_bool(0.5) { 0.5 } else { -0.5 } * size[axis];
            nalgebra::Point3::new((center[0] + p[0]) as f32, (center[1] + p[1]) as f32, (center[2] + p[2]) as f32)
        })
        .collect()
}

/// A detection with identity rotation.
pub fn detection(h: &Header, id: &str, class: &str, center: [f64; 3], size: [f64; 3]) -> Detection3D {
    let pose = Pose {
        position: Point { x: center[0], y: center[1], z: center[2] },
        orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
    };
    Detection3D {
        header: h.clone(),
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis { class_id: class.into(), score: 0.9 },
            pose: PoseWithCovariance { pose, ..PoseWithCovariance::default() },
        }],
        bbox: BoundingBox3D { center: pose, size: Vector3 { x: size[0], y: size[1], z: size[2] } },
        id: id.into(),
    }
}

/// One input frame: camera_info, clouds and detections with one stamp.
pub struct FrameMsgs {
    pub info: CameraInfo,
    pub clouds: ObjectCloudArray,
    pub dets: Detection3DArray,
}

/// A frame of `n` good detections (alternating mug / bowl), ids `<tag>-<i>`.
pub fn good_frame(sec: i32, tag: &str, n: usize) -> FrameMsgs {
    let h = header(sec, 0);
    let mut clouds = Vec::new();
    let mut dets = Vec::new();
    for i in 0..n {
        let class = if i % 2 == 0 { "mug" } else { "bowl" };
        let center = [0.12 * i as f64 - 0.25, 0.02, 0.7];
        let size = [0.12, 0.1, 0.09];
        let id = format!("{tag}-{i}");
        dets.push(detection(&h, &id, class, center, size));
        clouds.push(ObjectCloud { id: id.clone(), cloud: encode_xyz(h.clone(), &box_points(center, size, 300, i as u64)) });
    }
    FrameMsgs {
        info: CameraInfo::from_camera(h.clone(), &Camera::REAL275),
        clouds: ObjectCloudArray { header: h.clone(), clouds },
        dets: Detection3DArray { header: h, detections: dets },
    }
}

/// A PointCloud2 that claims more points than it carries.
pub fn truncated_cloud(h: &Header) -> PointCloud2 {
    let mut c = encode_xyz(h.clone(), &box_points([0.0, 0.0, 0.7], [0.1; 3], 50, 1));
    c.width = 5000;
    c.row_step = c.point_step * 5000;
    c
}

/// A test-side ROS 2 node: publishers of the node's inputs, readers of its outputs.
pub struct Rig {
    pub node: Node,
    pub info: Publisher<CameraInfo>,
    pub clouds: Publisher<ObjectCloudArray>,
    pub dets: Publisher<Detection3DArray>,
    pub status: Subscription<RefinementStatus>,
    pub refined: Subscription<Detection3DArray>,
    pub diagnostics: Subscription<DiagnosticArray>,
    set_params: Client<SetParametersRequest, SetParametersResponse>,
    get_params: Client<GetParametersRequest, GetParametersResponse>,
    describe_params: Client<DescribeParametersRequest, DescribeParametersResponse>,
    _context: ros2_client::Context,
}

/// The DDS topic of ROS topic `name` with message type `M`.
pub fn topic<M: RosMessage>(node: &Node, name: &str, qos: &ros2_client::QosProfile) -> ros2_client::dds::rustdds::Topic {
    let d = M::DEFINITION;
    node.create_topic(&Name::parse(name).unwrap(), MessageTypeName::new(d.package, d.name), qos).unwrap()
}

impl Rig {
    /// Creates the rig (its spinner runs on a thread of its own).
    pub fn new() -> Rig {
        let context = georef::ros::context::DdsEnv::from_env().unwrap().context().unwrap();
        let mut node = context.new_node(NodeName::new("/", "georef_test_rig").unwrap(), NodeOptions::new().enable_rosout(false)).unwrap();
        let qos = georef::ros::qos::QosChoice::Reliable.profile(500);
        let info = node.create_publisher(&topic::<CameraInfo>(&node, "/camera/camera_info", &qos), None).unwrap();
        let clouds = node.create_publisher(&topic::<ObjectCloudArray>(&node, "/georef/object_clouds", &qos), None).unwrap();
        let dets = node.create_publisher(&topic::<Detection3DArray>(&node, "/georef/detections", &qos), None).unwrap();
        let status = node.create_subscription(&topic::<RefinementStatus>(&node, "/georef/status", &qos), None).unwrap();
        let refined = node.create_subscription(&topic::<Detection3DArray>(&node, "/georef/refined", &qos), None).unwrap();
        let diagnostics = node.create_subscription(&topic::<DiagnosticArray>(&node, "/diagnostics", &qos), None).unwrap();
        let sqos = georef::ros::qos::QosChoice::Reliable.profile(10);
        let target = "/georef_refiner";
        let svc = |n: &str| Name::new(target, n).unwrap();
        let ty = |n: &str| ServiceTypeName::new("rcl_interfaces", n);
        let m = ServiceMapping::Enhanced;
        let set_params = node.create_client(m, &svc("set_parameters"), &ty("SetParameters"), sqos.clone(), sqos.clone()).unwrap();
        let get_params = node.create_client(m, &svc("get_parameters"), &ty("GetParameters"), sqos.clone(), sqos.clone()).unwrap();
        let describe_params =
            node.create_client(m, &svc("describe_parameters"), &ty("DescribeParameters"), sqos.clone(), sqos).unwrap();
        let spinner = node.spinner().unwrap();
        std::thread::spawn(move || futures::executor::block_on(spinner.spin()));
        Rig { node, info, clouds, dets, status, refined, diagnostics, set_params, get_params, describe_params, _context: context }
    }

    /// Waits until the node under test matches every rig endpoint.
    pub fn wait_matched(&self, limit: Duration) -> bool {
        if !self.wait_matched_without_camera_info(limit) {
            return false;
        }
        // The latest camera_info serves every frame: send one ahead of them.
        self.info.publish(CameraInfo::from_camera(header(0, 0), &Camera::REAL275)).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        true
    }

    /// As [`Rig::wait_matched`], without sending the camera_info.
    pub fn wait_matched_without_camera_info(&self, limit: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < limit {
            let n = &self.node;
            if self.info.get_subscription_count(n) > 0
                && self.clouds.get_subscription_count(n) > 0
                && self.dets.get_subscription_count(n) > 0
                && self.status.get_publisher_count(n) > 0
                && self.refined.get_publisher_count(n) > 0
            {
                std::thread::sleep(Duration::from_millis(300));
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    /// Publishes a frame's three messages.
    pub fn send(&self, f: &FrameMsgs) {
        self.info.publish(f.info.clone()).unwrap();
        self.clouds.publish(f.clouds.clone()).unwrap();
        self.dets.publish(f.dets.clone()).unwrap();
    }

    /// Collects statuses until `ids` all have one (or `limit` passes).
    pub fn statuses_for(&self, ids: &[String], limit: Duration) -> std::collections::BTreeMap<String, RefinementStatus> {
        let mut got = std::collections::BTreeMap::new();
        let start = Instant::now();
        while start.elapsed() < limit && !ids.iter().all(|i| got.contains_key(i)) {
            match self.status.take() {
                Ok(Some((s, _))) => {
                    got.insert(s.id.clone(), s);
                }
                _ => std::thread::sleep(Duration::from_millis(5)),
            }
        }
        got
    }

    /// Waits (up to `limit`) for `/diagnostics` to report `key` >= `min`; returns the
    /// last value seen (0 if none).
    pub fn diagnostic_at_least(&self, key: &str, min: u64, limit: Duration) -> u64 {
        let start = Instant::now();
        let mut last = 0;
        while start.elapsed() < limit {
            while let Ok(Some((d, _))) = self.diagnostics.take() {
                for s in d.status {
                    if let Some(v) = s.values.iter().find(|kv| kv.key == key).and_then(|kv| kv.value.parse().ok()) {
                        last = v;
                    }
                }
            }
            if last >= min {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        last
    }
}

fn call<Req, Resp>(node: &Node, client: &Client<Req, Resp>, req: Req) -> Resp
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let rt = tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap();
    rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(10), client.wait_for_service(node)).await.expect("parameter service never appeared");
        tokio::time::timeout(Duration::from_secs(10), client.async_call_service(req))
            .await
            .expect("parameter service call timed out")
            .expect("parameter service call failed")
    })
}

impl Rig {
    /// Sets one parameter of the node under test; returns (successful, reason).
    pub fn set_param(&self, name: &str, value: ParameterValue) -> (bool, String) {
        let req = SetParametersRequest { parameter: vec![ros2_client::Parameter { name: name.into(), value }.into()] };
        let r = call(&self.node, &self.set_params, req);
        let r = r.results.into_iter().next().expect("one result per parameter");
        (r.successful, r.reason)
    }

    /// Reads one parameter of the node under test.
    pub fn get_param(&self, name: &str) -> ParameterValue {
        let r = call(&self.node, &self.get_params, GetParametersRequest { names: vec![name.into()] });
        r.values.into_iter().next().map(ParameterValue::from).unwrap_or(ParameterValue::NotSet)
    }

    /// Describes one parameter of the node under test.
    pub fn describe_param(&self, name: &str) -> ros2_client::parameters::raw::ParameterDescriptor {
        let r = call(&self.node, &self.describe_params, DescribeParametersRequest { names: vec![name.into()] });
        r.values.into_iter().next().expect("one descriptor")
    }
}

/// The ids of a frame's detections.
pub fn ids(f: &FrameMsgs) -> Vec<String> {
    f.dets.detections.iter().map(|d| d.id.clone()).collect()
}
