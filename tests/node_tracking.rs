//! Tracking over DDS (in a private network namespace): a `georef synth --sequence`
//! bag with one cloud cut, played into `georef node` with `tracking:=true`, comes back
//! exactly as `georef replay --tracking` refines it: same refined poses, same status
//! codes, sources and frames since detection, the lost track included.

#[path = "node_support/mod.rs"]
mod support;

use georef::bag::{BagReader, BagWriter};
use georef::msgs::georef_msgs::{ObjectCloudArray, SOURCE_TRACK};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;
use support::*;

const FRAMES: u64 = 10;

/// A sequence bag (detections every 3rd frame) with frame 4's first cloud removed.
fn write_bag(dir: &Path) -> std::path::PathBuf {
    let synth = dir.join("seq.mcap");
    let o = Command::new(georef_bin())
        .current_dir(root())
        .args(["synth", "--split", "test", "--sequence", "robot-arm", "--seed", "5", "--frames", &FRAMES.to_string()])
        .args(["--detect-every", "3", "--objects-min", "2", "--objects-max", "3", "--max-points", "300", "--out"])
        .arg(&synth)
        .output()
        .unwrap();
    assert!(o.status.success(), "synth failed: {}", String::from_utf8_lossy(&o.stderr));
    let path = dir.join("in.mcap");
    let mut w = BagWriter::create(&path).unwrap();
    let mut frame = 0;
    for m in BagReader::open(&synth).unwrap() {
        let m = m.unwrap();
        if m.topic() == "/georef/object_clouds" {
            frame += 1;
            if frame == 5 {
                let mut c: ObjectCloudArray = m.decode().unwrap();
                c.clouds.remove(0);
                w.write("/georef/object_clouds", m.log_time(), &c).unwrap();
                continue;
            }
        }
        w.copy(&m).unwrap();
    }
    w.finish().unwrap();
    path
}

#[test]
fn tracking_node_refines_a_played_sequence_as_replay_does() {
    if !enter_netns("tracking_node_refines_a_played_sequence_as_replay_does") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = random_model(d);
    let input = write_bag(d);
    // Random weights fit no prior: keep every track, so the cut is what ends one.
    let replayed = d.join("replay.mcap");
    replay(&input, &replayed, &model, &["--tracking", "--track-min-fit", "0"]);
    let want = BagOutputs::read(&replayed);
    let want_status = track_statuses(&want);
    assert!(want_status.values().any(|s| s.0 == georef::status::StatusCode::TrackLost as u8), "{want_status:#?}");
    assert!(want_status.values().any(|s| s.1 == SOURCE_TRACK && s.0 == 0), "{want_status:#?}");

    let node_log = d.join("node.log");
    let model_arg = format!("model_path:={}", model.display());
    let mut node = ChildGuard::georef_env(
        &[
            "node", "--params", "config/georef.yaml", "-p", &model_arg, "-p", "frame_policy:=all", "-p", "queue_depth:=20", "-p",
            "tracking:=true", "-p", "track_min_fit:=0.0",
        ],
        &[("RUST_LOG", "info,georef::ros::node=debug,rustdds=warn,ros2_client=warn")],
        &node_log,
    );
    assert!(wait_for_log(&node_log, "inputs /camera/camera_info", Duration::from_secs(30)), "{}", std::fs::read_to_string(&node_log).unwrap());
    let recorded = d.join("rec.mcap");
    let rec_log = d.join("record.log");
    let expected_messages = (FRAMES as usize + want_status.len()).to_string();
    let mut rec = ChildGuard::georef(
        &["record", "--out", recorded.to_str().unwrap(), "--max-messages", &expected_messages, "/georef/refined", "/georef/status"],
        &rec_log,
    );
    for t in ["recording /georef/refined", "recording /georef/status"] {
        assert!(wait_for_log(&rec_log, t, Duration::from_secs(20)), "{}", std::fs::read_to_string(&rec_log).unwrap());
    }
    for t in ["/georef/refined: 1 matched subscribers", "/georef/status: 1 matched subscribers"] {
        assert!(wait_for_log(&node_log, t, Duration::from_secs(30)), "{}", std::fs::read_to_string(&node_log).unwrap());
    }
    // A quarter of the bag's 30 Hz, so the node's pairing never times a frame out.
    let play = Command::new(georef_bin())
        .current_dir(root())
        .args(["play", input.to_str().unwrap(), "--rate", "0.25", "--wait-for-subscribers", "10"])
        .env("RUST_LOG", "info,rustdds=warn,ros2_client=warn")
        .output()
        .unwrap();
    assert!(play.status.success(), "play failed: {}", String::from_utf8_lossy(&play.stderr));
    if rec.wait(Duration::from_secs(90)) != Some(0) {
        panic!(
            "record did not finish:\n{}\nnode:\n{}",
            std::fs::read_to_string(&rec_log).unwrap(),
            std::fs::read_to_string(&node_log).unwrap()
        );
    }
    let (code, _) = node.signal_and_wait("TERM", Duration::from_secs(5));
    assert_eq!(code, Some(0));
    let got = BagOutputs::read(&recorded);
    assert_eq!(track_statuses(&got), want_status, "same codes, sources, frames since detection and iterations");
    got.assert_same_poses(&want);
}

/// (code, source, frames since detection, iterations) by detection.
fn track_statuses(o: &BagOutputs) -> BTreeMap<OutputKey, (u8, u8, u32, u32)> {
    o.statuses.iter().map(|(k, s)| (k.clone(), (s.code, s.init_source, s.frames_since_detection, s.iterations))).collect()
}
