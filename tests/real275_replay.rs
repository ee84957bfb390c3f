//! End to end: the mini REAL275 fixture → `georef convert-real275` → `georef replay`
//! (ICP, which needs no weights) with the metrics table printed → `georef eval`.

use std::path::Path;
use std::process::{Command, Output};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/real275_mini");

fn georef(args: &[&std::ffi::OsStr]) -> String {
    let out: Output = Command::new(env!("CARGO_BIN_EXE_georef")).args(args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "georef {args:?}:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn converted_fixture_replays_and_scores() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("mini.mcap");
    let refined = dir.path().join("mini_icp.mcap");
    let root = Path::new(FIXTURE);
    let (real, init) = (
        root.join("REAL"),
        root.join("test_init_poses/init_pose_spd_nocs_real.json"),
    );
    georef(&[
        "convert-real275".as_ref(),
        "--root".as_ref(),
        real.as_os_str(),
        "--init".as_ref(),
        init.as_os_str(),
        "--out".as_ref(),
        bag.as_os_str(),
    ]);

    let text = georef(&[
        "replay".as_ref(),
        bag.as_os_str(),
        "--out".as_ref(),
        refined.as_os_str(),
        "--method".as_ref(),
        "icp".as_ref(),
        "--iterations".as_ref(),
        "2".as_ref(),
    ]);
    assert!(text.contains("3 frames refined, 15 statuses"), "{text}");
    let row = |name: &str| -> Vec<f64> {
        let line = text
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name:?} row in\n{text}"));
        line[name.len()..]
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect()
    };
    let initial = row("initial ");
    assert_eq!(initial.len(), 12);
    assert_eq!(row("iteration 2").len(), 12);

    // The initial row is the converted bag's own detections scored by `georef eval`.
    let json = georef(&[
        "eval".as_ref(),
        bag.as_os_str(),
        "--predictions".as_ref(),
        "/georef/detections".as_ref(),
        "--format".as_ref(),
        "json".as_ref(),
    ]);
    let m: serde_json::Value = serde_json::from_str(&json).unwrap();
    for (k, v) in georef::eval::METRIC_NAMES.iter().zip(&initial) {
        assert!(
            (m["mean"][k].as_f64().unwrap() - v).abs() < 0.051,
            "{k}: eval {} vs replay {v}",
            m["mean"][k]
        );
    }
    // Every true detection overlaps its ground truth (same class, pose and metric size
    // converted right): IoU25 is perfect for the four classes of the fixture, while the
    // false positives (score 0.05, ranked last) cannot lower it.
    for class in ["bottle", "bowl", "can", "laptop"] {
        assert_eq!(
            m["per_class"][class]["iou25"].as_f64(),
            Some(100.0),
            "{class}: {}",
            m["per_class"][class]
        );
    }
}
