//! End to end over DDS (in a private network namespace): `georef play` a bag into
//! `georef node`, `georef record` its outputs, and check that every detection came back
//! refined exactly as `georef replay` refines the same bag with the same weights.

#[path = "node_support/mod.rs"]
mod support;

use georef::bag::BagWriter;
use georef::geometry::Camera;
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use georef::msgs::pointcloud::encode_xyz;
use georef::msgs::sensor_msgs::CameraInfo;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::ros::context::DdsEnv;
use georef::ros::qos::QosChoice;
use ros2_client::{NodeName, NodeOptions, Subscription};
use std::path::Path;
use std::process::Command;
use std::time::Duration;
use support::*;

const FRAMES: i32 = 6;
const CLASSES: [&str; 4] = ["mug", "bowl", "can", "laptop"];

/// A bag of FRAMES frames at 10 Hz, four detections each, plus one unknown class.
fn write_bag(path: &Path) -> usize {
    let mut w = BagWriter::create(path).unwrap();
    let t0 = 1_000_000_000_000u64;
    w.write("/camera/camera_info", t0, &CameraInfo::from_camera(header(1000, 0), &Camera::REAL275)).unwrap();
    let mut detections = 0;
    for f in 0..FRAMES {
        let h = header(1000, (f as u32 + 1) * 100_000_000);
        let log_time = t0 + (f as u64 + 1) * 100_000_000;
        let mut dets = Vec::new();
        let mut clouds = Vec::new();
        for (k, class) in CLASSES.iter().chain(["teapot"].iter()).enumerate() {
            let center = [0.1 * k as f64 - 0.2, 0.03 * f as f64 - 0.05, 0.65 + 0.02 * k as f64];
            let size = [0.1 + 0.01 * k as f64, 0.12, 0.08];
            let id = format!("f{f}/{class}");
            dets.push(detection(&h, &id, class, center, size));
            clouds.push(ObjectCloud { id: id.clone(), cloud: encode_xyz(h.clone(), &box_points(center, size, 400, (f * 10) as u64 + k as u64)) });
            detections += 1;
        }
        w.write("/georef/object_clouds", log_time, &ObjectCloudArray { header: h.clone(), clouds }).unwrap();
        w.write("/georef/detections", log_time, &Detection3DArray { header: h, detections: dets }).unwrap();
    }
    w.finish().unwrap();
    detections
}

#[test]
fn played_bag_comes_back_refined_as_replay_refines_it() {
    if !enter_netns("played_bag_comes_back_refined_as_replay_refines_it") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = random_model(d);
    let input = d.join("in.mcap");
    let detections = write_bag(&input);

    let replayed = d.join("replay.mcap");
    replay(&input, &replayed, &model, &[]);

    let node_log = d.join("node.log");
    let model_arg = format!("model_path:={}", model.display());
    // `all`: every frame is refined however slow this machine is, as replay does.
    // Debug: the worker logs every frame it refines, for the failure message.
    let mut node = ChildGuard::georef_env(
        &["node", "--params", "config/georef.yaml", "-p", &model_arg, "-p", "frame_policy:=all", "-p", "queue_depth:=10"],
        &[("RUST_LOG", "info,georef::ros::node=debug,rustdds=warn,ros2_client=warn")],
        &node_log,
    );
    assert!(wait_for_log(&node_log, "inputs /camera/camera_info", Duration::from_secs(30)), "{}", std::fs::read_to_string(&node_log).unwrap());

    let recorded = d.join("rec.mcap");
    let rec_log = d.join("record.log");
    let expected_messages = (FRAMES as usize + detections).to_string();
    let mut rec = ChildGuard::georef(
        &["record", "--out", recorded.to_str().unwrap(), "--max-messages", &expected_messages, "/georef/refined", "/georef/status"],
        &rec_log,
    );
    for t in ["recording /georef/refined", "recording /georef/status"] {
        assert!(wait_for_log(&rec_log, t, Duration::from_secs(20)), "{}", std::fs::read_to_string(&rec_log).unwrap());
    }
    // The node's publishers must have matched the recorder before the first refined
    // frame goes out (volatile durability: anything earlier is lost). The node logs its
    // own side of each match, which is the side that decides.
    for t in ["/georef/refined: 1 matched subscribers", "/georef/status: 1 matched subscribers"] {
        assert!(wait_for_log(&node_log, t, Duration::from_secs(30)), "{}", std::fs::read_to_string(&node_log).unwrap());
    }

    let play = Command::new(georef_bin())
        .current_dir(root())
        .args(["play", input.to_str().unwrap(), "--wait-for-subscribers", "10"])
        .env("RUST_LOG", "info,rustdds=warn,ros2_client=warn")
        .output()
        .unwrap();
    assert!(play.status.success(), "play failed: {}", String::from_utf8_lossy(&play.stderr));

    if rec.wait(Duration::from_secs(60)) != Some(0) {
        panic!(
            "record did not finish:\n{}\nplay:\n{}\nnode:\n{}",
            std::fs::read_to_string(&rec_log).unwrap(),
            String::from_utf8_lossy(&play.stderr),
            std::fs::read_to_string(&node_log).unwrap()
        );
    }
    let (code, _) = node.signal_and_wait("TERM", Duration::from_secs(5));
    assert_eq!(code, Some(0));

    let (want, got) = (BagOutputs::read(&replayed), BagOutputs::read(&recorded));
    let codes = |o: &BagOutputs| o.statuses.iter().map(|(k, s)| (k.clone(), (s.code, s.iterations))).collect::<Vec<_>>();
    assert_eq!(want.statuses.len(), detections, "replay has a status per detection");
    assert_eq!(codes(&got), codes(&want), "same codes and iteration counts per detection");
    assert_eq!(want.refined.len(), FRAMES as usize * CLASSES.len(), "every known-class detection refined by replay");
    got.assert_same_poses(&want);
}

/// A reader that takes its samples late still gets every played message: `georef play`
/// keeps its writers for `--linger` after the last acknowledgement, because a RustDDS
/// reader loses what it acknowledged but had not taken once the writer is gone. (This
/// test's first version was `played_bag_comes_back_refined_as_replay_refines_it` failing
/// once in CI: the node, busy refining, took frame 6's second half too late.)
#[test]
fn a_slow_reader_gets_every_played_message() {
    if !enter_netns("a_slow_reader_gets_every_played_message") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    write_bag(&input);
    let context = DdsEnv::from_env().unwrap().context().unwrap();
    let mut node = context.new_node(NodeName::new("/", "slow_reader").unwrap(), NodeOptions::new().enable_rosout(false)).unwrap();
    let qos = QosChoice::Reliable.profile(500);
    let dets: Subscription<Detection3DArray> =
        node.create_subscription(&topic::<Detection3DArray>(&node, "/georef/detections", &qos), None).unwrap();
    let spinner = node.spinner().unwrap();
    std::thread::spawn(move || futures::executor::block_on(spinner.spin()));

    // 20× speed: the six frames go out within 30 ms, between two of the reader's takes.
    let mut play = Command::new(georef_bin())
        .current_dir(root())
        .args(["play", input.to_str().unwrap(), "--topic", "/georef/detections", "--wait-for-subscribers", "10", "--rate", "20"])
        .env("RUST_LOG", "warn,rustdds=error")
        .spawn()
        .unwrap();
    let mut got = 0;
    let started = std::time::Instant::now();
    let status = loop {
        std::thread::sleep(Duration::from_millis(300));
        while let Ok(Some(_)) = dets.take() {
            got += 1;
        }
        if let Some(status) = play.try_wait().unwrap() {
            break status;
        }
        assert!(started.elapsed() < Duration::from_secs(30), "play did not finish");
    };
    while let Ok(Some(_)) = dets.take() {
        got += 1;
    }
    assert!(status.success(), "play failed");
    assert_eq!(got, FRAMES as usize, "every played frame's detections taken");
}
