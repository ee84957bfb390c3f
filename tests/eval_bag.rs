//! `georef eval BAG`: ground truth and predictions read from a real MCAP bag written in
//! the test, paired by stamp; expected numbers are worked out by hand.

use std::path::Path;
use std::process::{Command, Output};

use georef::bag::BagWriter;
use georef::eval::bag::frames_from_bag;
use georef::frame::{detection_message, ground_truth_message, GroundTruthObject};
use georef::geometry::PoseEstimate;
use georef::msgs::builtin_interfaces::Time;
use georef::msgs::std_msgs::Header;
use georef::msgs::vision_msgs::{Detection3D, Detection3DArray};
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde_json::Value;

fn header(sec: i32) -> Header {
    Header {
        stamp: Time { sec, nanosec: 0 },
        frame_id: "camera".into(),
    }
}

fn pose(rotation: Matrix3<f64>, t: [f64; 3], size: [f64; 3]) -> PoseEstimate {
    PoseEstimate {
        rotation,
        translation: Vector3::from(t),
        size: Vector3::from(size),
    }
}

fn turned(deg: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians()).matrix()
}

/// A detection the way the refiner publishes one.
fn detection(category: &str, p: &PoseEstimate, score: f64, id: &str, sec: i32) -> Detection3D {
    detection_message(&header(sec), id, category, p, score)
}

fn array(sec: i32, detections: Vec<Detection3D>) -> Detection3DArray {
    Detection3DArray {
        header: header(sec),
        detections,
    }
}

/// A ground-truth object; `handle_visible` only for mugs, as a converter writes it.
fn object(class: &str, estimate: PoseEstimate, handle_visible: Option<bool>) -> GroundTruthObject {
    GroundTruthObject {
        id: class.into(),
        class: class.into(),
        estimate,
        handle_visible,
    }
}

fn gt_array(sec: i32, objects: &[GroundTruthObject]) -> Detection3DArray {
    array(
        sec,
        objects
            .iter()
            .map(|o| ground_truth_message(&header(sec), o))
            .collect(),
    )
}

const MUG_SIZE: [f64; 3] = [0.12, 0.1, 0.06];
const CUBE: [f64; 3] = [0.1, 0.1, 0.1];

/// Stamp 1: a mug whose handle is hidden; refined turned 90° about y (a perfect match
/// for a symmetric mug), initially 3 cm off. Stamp 2: a camera, refined exactly plus a
/// low-score duplicate. Stamp 3: a can nobody predicted. Stamp 4: predictions only.
fn write_bag(path: &Path, gt_class_at_2: &str) {
    let at_1m = |r, size| pose(r, [0.0, 0.0, 1.0], size);
    let mug = object("mug", at_1m(Matrix3::identity(), MUG_SIZE), Some(false));
    let camera = object("camera", at_1m(Matrix3::identity(), CUBE), None);
    let can = object("can", at_1m(Matrix3::identity(), CUBE), None);
    let mut w = BagWriter::create(path).unwrap();
    let ns = |sec: i32| sec as u64 * 1_000_000_000;
    w.write(
        "/georef/ground_truth",
        ns(1),
        &gt_array(1, std::slice::from_ref(&mug)),
    )
    .unwrap();
    w.write(
        "/georef/detections",
        ns(1),
        &array(
            1,
            vec![detection(
                "mug",
                &pose(Matrix3::identity(), [0.03, 0.0, 1.0], MUG_SIZE),
                0.8,
                "0",
                1,
            )],
        ),
    )
    .unwrap();
    w.write(
        "/georef/refined",
        ns(1),
        &array(
            1,
            vec![detection(
                "mug",
                &at_1m(turned(90.0), MUG_SIZE),
                0.8,
                "0",
                1,
            )],
        ),
    )
    .unwrap();

    let mut cam_gt = gt_array(2, std::slice::from_ref(&camera));
    cam_gt.detections[0].results[0].hypothesis.class_id = gt_class_at_2.into();
    w.write("/georef/ground_truth", ns(2), &cam_gt).unwrap();
    w.write(
        "/georef/detections",
        ns(2),
        &array(2, vec![detection("camera", &camera.estimate, 0.9, "0", 2)]),
    )
    .unwrap();
    w.write(
        "/georef/refined",
        ns(2),
        &array(
            2,
            vec![
                detection("camera", &camera.estimate, 0.9, "0", 2),
                detection("camera", &camera.estimate, 0.3, "1", 2),
            ],
        ),
    )
    .unwrap();

    w.write(
        "/georef/ground_truth",
        ns(3),
        &gt_array(3, std::slice::from_ref(&can)),
    )
    .unwrap();
    w.write(
        "/georef/refined",
        ns(4),
        &array(4, vec![detection("can", &can.estimate, 0.9, "0", 4)]),
    )
    .unwrap();
    w.finish().unwrap();
}

fn georef(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(args)
        .output()
        .unwrap()
}

fn metrics(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn assert_class(v: &Value, class: &str, want: [f64; 12]) {
    for (name, w) in georef::eval::METRIC_NAMES.iter().zip(want) {
        let got = v["per_class"][class][name].as_f64().unwrap();
        assert!(
            (got - w).abs() < 1e-9,
            "{class} {name}: {got}, expected {w}"
        );
    }
}

#[test]
fn refined_and_initial_poses_from_a_bag() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("scored.mcap");
    write_bag(&bag, "camera");
    let path = bag.to_str().unwrap();

    let read = frames_from_bag(&bag, "/georef/refined", "/georef/ground_truth").unwrap();
    let ids: Vec<&str> = read.frames.iter().map(|f| f.id.as_str()).collect();
    assert_eq!(ids, ["1.000000000", "2.000000000", "3.000000000"]);
    assert_eq!(read.unpaired_predictions, 1);
    assert!(read.damage.is_empty());
    assert!(!read.frames[0].gt[0].handle_visible);
    assert!(read.frames[2].pred.is_empty());

    // Refined (default topic): mug and camera perfect, the duplicate trails; the can at
    // stamp 3 is missed and the can predicted at stamp 4 has no ground truth.
    let out = georef(&["eval", path, "--format", "json"]);
    let v = metrics(&out);
    assert_class(&v, "mug", [100.0; 12]);
    assert_class(&v, "camera", [100.0; 12]);
    assert_class(&v, "can", [0.0; 12]);
    assert!((v["mean"]["iou50"].as_f64().unwrap() - 200.0 / 6.0).abs() < 1e-9);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("1 prediction stamps have no ground truth")
    );

    // Initial poses: the mug 3 cm off along x: IoU 0.09/0.15 = 0.6, 0°, 3 cm.
    let v = metrics(&georef(&[
        "eval",
        path,
        "--predictions",
        "/georef/detections",
        "--format",
        "json",
    ]));
    assert_class(
        &v,
        "mug",
        [
            100.0, 100.0, 0.0, 0.0, 100.0, 0.0, 100.0, 100.0, 100.0, 100.0, 0.0, 100.0,
        ],
    );
    assert_class(&v, "camera", [100.0; 12]);

    // The table names every class.
    let out = georef(&["eval", path]);
    assert!(out.status.success());
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(
        table
            .lines()
            .any(|l| l.starts_with("mug") && l.contains("100.0")),
        "{table}"
    );
}

#[test]
fn bag_errors_name_the_topic_or_the_frame() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bad.mcap");
    write_bag(&bag, "teapot");
    let path = bag.to_str().unwrap();
    let out = georef(&["eval", path]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("frame 2.000000000") && err.contains("ground truth") && err.contains("teapot"),
        "{err}"
    );

    write_bag(&bag, "camera");
    let out = georef(&["eval", path, "--predictions", "/georef/nope"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no messages on /georef/nope") && err.contains("/georef/refined"),
        "{err}"
    );

    let out = georef(&["eval", dir.path().join("absent.mcap").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("absent.mcap"));
}

#[test]
fn a_truncated_bag_is_scored_up_to_the_damage() {
    // 300 frames of one camera each, refined exactly: whatever part survives scores 100.
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("long.mcap");
    let mut w = BagWriter::create(&bag).unwrap();
    let camera = object(
        "camera",
        pose(Matrix3::identity(), [0.0, 0.0, 1.0], CUBE),
        None,
    );
    for sec in 1..=300 {
        let ns = sec as u64 * 1_000_000_000;
        w.write(
            "/georef/ground_truth",
            ns,
            &gt_array(sec, std::slice::from_ref(&camera)),
        )
        .unwrap();
        // Padding so that the bag spans several chunks.
        let mut refined = array(
            sec,
            vec![detection("camera", &camera.estimate, 0.9, "0", sec)],
        );
        refined.detections[0].id = "x".repeat(4000);
        w.write("/georef/refined", ns, &refined).unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&bag).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();

    let read = frames_from_bag(&cut, "/georef/refined", "/georef/ground_truth").unwrap();
    assert!(!read.damage.is_empty());
    assert!(
        !read.frames.is_empty() && read.frames.len() < 300,
        "{} frames",
        read.frames.len()
    );
    let out = georef(&["eval", cut.to_str().unwrap(), "--format", "json"]);
    // Exit 3: scored, from a damaged bag.
    assert_eq!(out.status.code(), Some(3), "{}", String::from_utf8_lossy(&out.stderr));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("damaged"));
    // The last frame read may have lost its prediction to the cut: at most one miss.
    let ap = v["per_class"]["camera"]["iou75"].as_f64().unwrap();
    let n = read.frames.len() as f64;
    assert!(
        ap >= 100.0 * (n - 1.0) / n - 1e-9,
        "AP {ap} over {n} frames"
    );
}
