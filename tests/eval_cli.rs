//! `georef eval --json`: the results-file format, its errors, and both output formats,
//! through the real binary and real files.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::{json, Value};

const IDENTITY_AT_1M: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 1.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// 90° about y, one metre ahead.
const TURNED_AT_1M: [[f64; 4]; 4] = [
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [-1.0, 0.0, 0.0, 1.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn run(dir: &Path, doc: &str, extra: &[&str]) -> Output {
    let path = dir.join("results.json");
    std::fs::write(&path, doc).unwrap();
    Command::new(env!("CARGO_BIN_EXE_georef"))
        .arg("eval")
        .arg("--json")
        .arg(&path)
        .args(extra)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Two frames: a mug turned 90° about y whose handle is hidden (a perfect match), and a
/// camera matched exactly plus a duplicate of lower score.
fn sample() -> Value {
    json!({"frames": [
        {"id": "scene_1/0000",
         "gt": [{"class": "mug", "pose": IDENTITY_AT_1M, "size": [0.12, 0.1, 0.06], "handle_visible": false}],
         "pred": [{"class": "mug", "pose": TURNED_AT_1M, "size": [0.12, 0.1, 0.06], "score": 0.8}]},
        {"id": 17,
         "gt": [{"class": "camera", "pose": IDENTITY_AT_1M, "size": [0.1, 0.1, 0.1]}],
         "pred": [{"class": "camera", "pose": IDENTITY_AT_1M, "size": [0.1, 0.1, 0.1], "score": 0.9},
                  {"class": "Camera", "pose": IDENTITY_AT_1M, "size": [0.1, 0.1, 0.1], "score": 0.3}]},
        {"id": "empty"}
    ]})
}

#[test]
fn json_format_prints_the_issue_shape_in_percent() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(dir.path(), &sample().to_string(), &["--format", "json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let names = [
        "iou25",
        "iou50",
        "iou75",
        "5deg2cm",
        "5deg5cm",
        "10deg2cm",
        "10deg5cm",
        "10deg10cm",
        "5deg",
        "10deg",
        "2cm",
        "5cm",
    ];
    assert_eq!(v.as_object().unwrap().len(), 2);
    assert_eq!(v["per_class"].as_object().unwrap().len(), 6);
    for name in names {
        // Mug (handle hidden, so symmetric) and camera are perfect; the duplicate camera
        // trails its true positive, costing nothing. Four classes without data: 0.
        assert_eq!(v["per_class"]["mug"][name], 100.0, "mug {name}");
        assert_eq!(v["per_class"]["camera"][name], 100.0, "camera {name}");
        assert_eq!(v["per_class"]["bottle"][name], 0.0, "bottle {name}");
        let mean = v["mean"][name].as_f64().unwrap();
        assert!((mean - 200.0 / 6.0).abs() < 1e-9, "mean {name} = {mean}");
    }
}

#[test]
fn visible_handle_makes_the_turned_mug_wrong() {
    // Same file with the handle visible: IoU 1/3 (25 only), 90° rotation error, so only
    // the rotation-free 2cm and 5cm metrics hold.
    let mut doc = sample();
    doc["frames"][0]["gt"][0]["handle_visible"] = json!(true);
    let dir = tempfile::tempdir().unwrap();
    let out = run(dir.path(), &doc.to_string(), &["--format", "json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let mug = &v["per_class"]["mug"];
    assert_eq!(mug["iou25"], 100.0);
    assert_eq!(mug["iou50"], 0.0);
    assert_eq!(mug["10deg10cm"], 0.0);
    assert_eq!(mug["5deg"], 0.0);
    assert_eq!(mug["2cm"], 100.0);
}

#[test]
fn table_format_lists_every_class_and_the_mean() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(dir.path(), &sample().to_string(), &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].contains("IoU25") && lines[0].contains("10°10cm") && lines[0].contains("#gt"));
    for (line, class) in lines[1..8]
        .iter()
        .zip(["bottle", "bowl", "camera", "can", "laptop", "mug", "mean"])
    {
        assert!(line.starts_with(class), "{line}");
    }
    // camera: 100.0 everywhere, 1 gt, 2 predictions.
    let camera: Vec<&str> = lines[3].split_whitespace().collect();
    assert_eq!(camera.len(), 15, "{}", lines[3]);
    assert!(camera[1..13].iter().all(|v| *v == "100.0"), "{}", lines[3]);
    assert_eq!(&camera[13..], ["1", "2"]);
    assert!(
        lines[7].split_whitespace().skip(1).all(|v| v == "33.3"),
        "{}",
        lines[7]
    );
    assert!(text.contains("no ground truth for bottle, bowl, can, laptop"));
}

fn expect_error(doc: &str, needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let out = run(dir.path(), doc, &[]);
    assert!(!out.status.success(), "accepted {doc}");
    let err = stderr(&out);
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "error does not mention {n:?}:\n{err}");
    }
}

#[test]
fn bad_input_is_a_clear_error_naming_the_frame() {
    expect_error("{\"frames\": [", &["not a results file", "EOF"]);
    expect_error("[1, 2]", &["not a results file"]);

    let mut doc = sample();
    doc["frames"][1]["pred"][0]["class"] = json!("teapot");
    expect_error(&doc.to_string(), &["frame 17", "pred[0]", "teapot"]);

    // A scaled pose (sRT, as NOCS files hold): not a rotation.
    let mut doc = sample();
    doc["frames"][0]["gt"][0]["pose"] =
        json!([[2.0, 0, 0, 0], [0, 2.0, 0, 0], [0, 0, 2.0, 1], [0, 0, 0, 1]]);
    expect_error(
        &doc.to_string(),
        &[
            "frame \"scene_1/0000\"",
            "gt[0]",
            "not a rotation",
            "without scale",
        ],
    );

    // A reflection has det −1.
    let mut doc = sample();
    doc["frames"][0]["pred"][0]["pose"] =
        json!([[-1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]]);
    expect_error(
        &doc.to_string(),
        &["frame \"scene_1/0000\"", "pred[0]", "det = -1"],
    );

    let mut doc = sample();
    doc["frames"][0]["pred"][0]["pose"] =
        json!([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 1, 1]]);
    expect_error(&doc.to_string(), &["pred[0]", "last row"]);

    let mut doc = sample();
    doc["frames"][0]["pred"][0]["pose"] = json!([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]);
    expect_error(
        &doc.to_string(),
        &["frame \"scene_1/0000\"", "pred[0]", "4 rows of 4"],
    );

    let mut doc = sample();
    doc["frames"][1]["gt"][0]["size"] = json!([0.1, 0.0, 0.1]);
    expect_error(&doc.to_string(), &["frame 17", "gt[0]", "positive"]);

    let mut doc = sample();
    doc["frames"][1]["pred"][1]
        .as_object_mut()
        .unwrap()
        .remove("score");
    expect_error(&doc.to_string(), &["frame 17", "score"]);

    // A misspelt key is not silently defaulted.
    let mut doc = sample();
    doc["frames"][0]["gt"][0]["handle_visibility"] = json!(0);
    expect_error(
        &doc.to_string(),
        &["frame \"scene_1/0000\"", "handle_visibility"],
    );

    let mut doc = sample();
    doc["frames"][2]["id"] = json!([1]);
    expect_error(
        &doc.to_string(),
        &["frame #2", "id must be a string or a number"],
    );
}

#[test]
fn missing_file_and_missing_source_are_errors() {
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["eval", "--json", "/nonexistent/results.json"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(stderr(&out).contains("/nonexistent/results.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .arg("eval")
        .output()
        .unwrap();
    assert!(!out.status.success());
}
