//! Cross-check against the authors' own evaluation code.
//!
//! Set `GEOREF_RELEASE_TEST_UTILS` to a copy of the release's
//! `core/georef/engine/test_utils.py` (repository Lynne-Zheng-Linfang/GeoReF, commit
//! 57b86981d756d0fdd8ce7327ef096dca5fadd29a; CATRE's `core/catre/engine/test_utils.py`
//! is identical) and have `numpy` and `tqdm` importable by `python3`. The test builds a
//! crowded random test set, scores it here and with the release's
//! `compute_independent_mAP` (thresholds as its evaluator passes them), and compares all
//! 84 numbers. Without the variable it says so and checks nothing.

use std::process::Command;

use georef::eval::{evaluate, FrameEval, GroundTruth, Prediction, METRIC_NAMES};
use georef::geometry::{Category, PoseEstimate};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

/// Calls the release on the frames of a results file and prints its numbers as
/// `{"mean": {...}, "per_class": {...}}` in percent. Only glue: the scoring is theirs.
const DRIVER: &str = r#"
import json, os, sys
import numpy as np
sys.path.insert(0, os.path.dirname(sys.argv[1]))
from importlib import import_module
release = import_module(os.path.splitext(os.path.basename(sys.argv[1]))[0])
names = ["bottle", "bowl", "camera", "can", "laptop", "mug"]
results = []
for f in json.load(open(sys.argv[2]))["frames"]:
    gt, pr = f["gt"], f["pred"]
    results.append(dict(
        gt_class_ids=np.array([names.index(g["class"]) + 1 for g in gt]),
        gt_RTs=np.array([g["pose"] for g in gt]),
        gt_scales=np.array([g["size"] for g in gt]),
        gt_handle_visibility=np.array([int(g["handle_visible"]) for g in gt]),
        pred_bboxes=np.array([[1, 1, 2, 2] for _ in pr]).reshape(-1, 4),
        pred_class_ids=np.array([names.index(p["class"]) + 1 for p in pr]),
        pred_scales=np.array([p["size"] for p in pr]).reshape(-1, 3),
        pred_scores=np.array([p["score"] for p in pr], dtype=np.float32),
        pred_RTs=np.array([p["pose"] for p in pr]).reshape(-1, 4, 4)))
iou, pose = release.compute_independent_mAP(results, ["BG"] + names, degree_thresholds=[5, 10],
    shift_thresholds=[2, 5, 10], iou_3d_thresholds=[0.1, 0.25, 0.5, 0.75])
keys = sys.argv[3].split(",")
def row(i):
    v = [iou[i, 1], iou[i, 2], iou[i, 3], pose[i, 0, 0], pose[i, 0, 1], pose[i, 1, 0], pose[i, 1, 1],
         pose[i, 1, 2], pose[i, 0, -1], pose[i, 1, -1], pose[i, -1, 0], pose[i, -1, 1]]
    return {k: 100 * float(x) for k, x in zip(keys, v)}
print(json.dumps({"mean": row(len(names) + 1), "per_class": {n: row(i + 1) for i, n in enumerate(names)}}))
"#;

fn matrix4(p: &PoseEstimate) -> Value {
    json!(p.matrix4())
}

/// Up to 7 objects per frame from two categories, close together, 0–2 predictions each
/// (duplicates, misses), stray false positives, empty frames; distinct random scores.
fn crowded(n: usize) -> Vec<FrameEval> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    (0..n)
        .map(|f| {
            let pair = [Category::ALL[rng.random_range(0..5)], Category::Mug];
            let mut gt = Vec::new();
            let mut pred = Vec::new();
            for _ in 0..rng.random_range(0..8) {
                let category = pair[rng.random_range(0..2)];
                let r = Rotation3::from_euler_angles(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-0.5..0.5),
                );
                let t = Vector3::new(
                    rng.random_range(-0.15..0.15),
                    rng.random_range(-0.1..0.1),
                    rng.random_range(0.6..0.8),
                );
                let s = Vector3::from_fn(|_, _| rng.random_range(0.05..0.2));
                let truth = PoseEstimate {
                    rotation: *r.matrix(),
                    translation: t,
                    size: s,
                };
                gt.push(GroundTruth {
                    category,
                    pose: truth,
                    handle_visible: rng.random_bool(0.5),
                });
                for _ in 0..[0, 1, 1, 1, 2][rng.random_range(0..5)] {
                    let turn = Rotation3::from_euler_angles(
                        rng.random_range(-0.3..0.3),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-0.3..0.3),
                    );
                    let estimate = PoseEstimate {
                        rotation: *(r * turn).matrix(),
                        translation: t + Vector3::from_fn(|_, _| rng.random_range(-0.05..0.05)),
                        size: s.map(|v| v * rng.random_range(0.7..1.3)),
                    };
                    pred.push(Prediction {
                        category,
                        pose: estimate,
                        score: rng.random_range(0.0..1.0),
                    });
                }
            }
            if rng.random_bool(0.3) {
                let category = Category::ALL[rng.random_range(0..4)];
                let stray = PoseEstimate {
                    rotation: *Rotation3::from_euler_angles(0.0, rng.random_range(-3.0..3.0), 0.0)
                        .matrix(),
                    translation: Vector3::new(rng.random_range(-0.2..0.2), 0.0, 0.7),
                    size: Vector3::repeat(0.1),
                };
                pred.push(Prediction {
                    category,
                    pose: stray,
                    score: rng.random_range(0.0..1.0),
                });
            }
            FrameEval {
                id: f.to_string(),
                gt,
                pred,
            }
        })
        .collect()
}

// The release's code cannot be vendored or fetched in CI, so this check runs on demand:
// GEOREF_RELEASE_TEST_UTILS=/path/to/test_utils.py cargo test --test eval_release -- --ignored
#[test]
#[ignore = "needs the release's test_utils.py in GEOREF_RELEASE_TEST_UTILS"]
fn matches_the_release_evaluation_code() {
    let release = std::env::var_os("GEOREF_RELEASE_TEST_UTILS")
        .expect("GEOREF_RELEASE_TEST_UTILS must name the release's test_utils.py");
    let frames = crowded(400);
    let doc = json!({"frames": frames.iter().map(|f| json!({
        "id": f.id,
        "gt": f.gt.iter().map(|g| json!({"class": g.category.name(), "pose": matrix4(&g.pose),
            "size": [g.pose.size.x, g.pose.size.y, g.pose.size.z], "handle_visible": g.handle_visible})).collect::<Vec<_>>(),
        "pred": f.pred.iter().map(|p| json!({"class": p.category.name(), "pose": matrix4(&p.pose),
            "size": [p.pose.size.x, p.pose.size.y, p.pose.size.z], "score": p.score})).collect::<Vec<_>>(),
    })).collect::<Vec<_>>()});
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("results.json");
    std::fs::write(&data, doc.to_string()).unwrap();
    let driver = dir.path().join("driver.py");
    std::fs::write(&driver, DRIVER).unwrap();
    // The release module is imported from its own directory, under its own name.
    let out = Command::new("python3")
        .arg(&driver)
        .arg(&release)
        .arg(&data)
        .arg(METRIC_NAMES.join(","))
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "release evaluation failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: Value = serde_json::from_slice(&out.stdout).unwrap();

    // Scores are stored as float32 on their side; ties are impossible with these scores,
    // and recalls in float32 move AP by ~1e-6 points.
    let ours = serde_json::to_value(evaluate(
        &georef::eval::frames_from_json(&doc.to_string()).unwrap(),
    ))
    .unwrap();
    let mut compared = 0;
    for group in std::iter::once("mean".to_string())
        .chain(Category::ALL.iter().map(|c| c.name().to_string()))
    {
        let (a, b) = if group == "mean" {
            (&ours["mean"], &theirs["mean"])
        } else {
            (&ours["per_class"][&group], &theirs["per_class"][&group])
        };
        for k in METRIC_NAMES {
            let (x, y) = (a[k].as_f64().unwrap(), b[k].as_f64().unwrap());
            assert!((x - y).abs() < 1e-4, "{group} {k}: georef {x}, release {y}");
            compared += 1;
        }
    }
    assert_eq!(compared, 84);
}
