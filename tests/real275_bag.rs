//! The bag written from the mini REAL275 fixture: read back with our reader, checked
//! with the official Python MCAP readers against the fixture's expected.json, and
//! written by the `georef convert-real275` command line.

use std::path::Path;
use std::process::Command;

use georef::bag::BagReader;
use georef::msgs::georef_msgs::ObjectCloudArray;
use georef::msgs::pointcloud::decode_xyz;
use georef::msgs::sensor_msgs::CameraInfo;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::frame::{TOPIC_CAMERA_INFO, TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use georef::real275::bag::write_bag;
use georef::real275::dataset::Options;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/real275_mini");

fn options() -> Options {
    let root = Path::new(FIXTURE);
    Options::new(root.join("REAL"), root.join("test_init_poses/init_pose_spd_nocs_real.json"))
}

#[test]
fn bag_holds_every_frame_in_the_replay_layout() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("real275_mini.mcap");
    let mut calls = Vec::new();
    let summary = write_bag(&options(), &out, |done, total| calls.push((done, total))).unwrap();
    assert_eq!(calls, vec![(1, 3), (2, 3), (3, 3)]);
    assert_eq!(summary.frames_converted, 3);

    let mut per_topic = std::collections::BTreeMap::<String, Vec<u64>>::new();
    let mut points = 0u64;
    for m in BagReader::open(&out).unwrap() {
        let m = m.unwrap();
        per_topic.entry(m.topic().to_string()).or_default().push(m.log_time());
        match m.topic() {
            t if t == TOPIC_CAMERA_INFO => {
                let c = m.decode::<CameraInfo>().unwrap().camera().unwrap();
                assert_eq!((c.fx, c.fy, c.cx, c.cy), (591.0125, 590.16775, 322.525, 244.11084));
            }
            t if t == TOPIC_OBJECT_CLOUDS => {
                for c in m.decode::<ObjectCloudArray>().unwrap().clouds {
                    points += decode_xyz(&c.cloud).unwrap().len() as u64;
                }
            }
            t if t == TOPIC_DETECTIONS || t == TOPIC_GROUND_TRUTH => {
                m.decode::<Detection3DArray>().unwrap();
            }
            t => panic!("unexpected topic {t}"),
        }
    }
    let stamps = vec![1_000_000_000_000u64, 1_000_100_000_000, 2_000_000_000_000];
    assert_eq!(per_topic.len(), 4);
    for (topic, times) in &per_topic {
        assert_eq!(times, &stamps, "{topic}");
    }
    assert_eq!(points, summary.points);
}

#[test]
fn bag_decodes_in_python_and_matches_the_fixture() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("real275_mini.mcap");
    write_bag(&options(), &out, |_, _| {}).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/real275_check_bag.py");
    let r = Command::new("python3")
        .arg(script)
        .arg(&out)
        .arg(Path::new(FIXTURE).join("expected.json"))
        .output()
        .expect("python3 with mcap and mcap-ros2-support is needed");
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(stdout.lines().filter(|l| l.ends_with("points ok")).count(), 3, "{stdout}");
}

#[test]
fn command_line_converts_and_prints_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cli.mcap");
    let root = Path::new(FIXTURE);
    let r = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["convert-real275", "--root"])
        .arg(root.join("REAL"))
        .arg("--init")
        .arg(root.join("test_init_poses/init_pose_spd_nocs_real.json"))
        .arg("--out")
        .arg(&out)
        .args(["--scenes", "scene_1", "--limit", "1", "--intrinsics", "591.0125,590.16775,322.525,244.11084"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    assert!(stdout.contains("frames: 1 converted of 1 listed, 0 skipped"), "{stdout}");
    assert!(stdout.contains("detections: 5 (1 false positives"), "{stdout}");
    assert!(stdout.contains(&format!("points: {}", 10901 + 5438 + 7742 + 15770 + 147)), "{stdout}");
    assert_eq!(BagReader::open(&out).unwrap().count(), 4);

    // A bad argument and a missing root are errors, not panics, and leave no bag.
    let bad = dir.path().join("bad.mcap");
    let r = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["convert-real275", "--root", "/nonexistent", "--init", "/nonexistent.json", "--out"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("test_list.txt"));
    assert!(!bad.exists());
    let r = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["convert-real275", "--root", "x", "--init", "y", "--out", "z", "--intrinsics", "1,2,3"])
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("fx,fy,cx,cy"));
}
