//! NOCS metrics on hand-computed cases. Every expected number is worked out in the
//! comment above its assertion from the release's definitions.

use georef::eval::{box_iou, evaluate, FrameEval, GroundTruth, MetricSet, Metrics, Prediction};
use georef::geometry::{Category, PoseEstimate};
use nalgebra::{Matrix3, Rotation3, Vector3};

const EPS: f64 = 1e-9;

fn about_y(deg: f64) -> Matrix3<f64> {
    *Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians()).matrix()
}

fn pose(rotation: Matrix3<f64>, t: [f64; 3], size: [f64; 3]) -> PoseEstimate {
    PoseEstimate {
        rotation,
        translation: Vector3::from(t),
        size: Vector3::from(size),
    }
}

fn gt(category: Category, pose: PoseEstimate) -> GroundTruth {
    GroundTruth {
        category,
        pose,
        handle_visible: true,
    }
}

fn pred(category: Category, pose: PoseEstimate, score: f64) -> Prediction {
    Prediction {
        category,
        pose,
        score,
    }
}

fn frame(id: &str, gt: Vec<GroundTruth>, pred: Vec<Prediction>) -> FrameEval {
    FrameEval {
        id: id.into(),
        gt,
        pred,
    }
}

/// A 10 cm cube one metre in front of the camera.
fn cube() -> PoseEstimate {
    pose(Matrix3::identity(), [0.0, 0.0, 1.0], [0.1, 0.1, 0.1])
}

fn assert_set(got: &MetricSet, want: [f64; 12], what: &str) {
    for (k, (g, w)) in got.values().iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() < 1e-6,
            "{what}: metric {} is {g}, expected {w}",
            georef::eval::METRIC_NAMES[k]
        );
    }
}

fn class(m: &Metrics, c: Category) -> &MetricSet {
    &m.per_class[&c]
}

#[test]
fn iou_of_known_boxes() {
    let a = pose(Matrix3::identity(), [0.0, 0.0, 1.0], [0.1, 0.2, 0.3]);
    assert!((box_iou(&a, &a, false) - 1.0).abs() < EPS);

    // Shifted by half its x extent: overlap 0.05·0.2·0.3 = 0.003, union 0.006·2 − 0.003.
    let shifted = pose(Matrix3::identity(), [0.05, 0.0, 1.0], [0.1, 0.2, 0.3]);
    assert!((box_iou(&shifted, &a, false) - 1.0 / 3.0).abs() < EPS);

    // Turned 90° about y its camera box is 0.3 × 0.2 × 0.1: overlap 0.1·0.2·0.1 = 0.002,
    // union 0.006 + 0.006 − 0.002 = 0.01, IoU 0.2. Symmetric: a 90° (or 180°) step of the
    // 20 turns the prediction back, IoU 1.
    let turned = pose(about_y(90.0), [0.0, 0.0, 1.0], [0.1, 0.2, 0.3]);
    assert!((box_iou(&turned, &a, false) - 0.2).abs() < EPS);
    assert!((box_iou(&turned, &a, true) - 1.0).abs() < EPS);

    // A cube of side s turned 45° about y: its camera-aligned box is s√2 × s × s√2, twice
    // the volume, containing the other: IoU = s³ / 2s³ = 0.5 (the oriented boxes' IoU
    // would be higher: the metric is on the axis-aligned boxes).
    let c = cube();
    let c45 = pose(about_y(45.0), [0.0, 0.0, 1.0], [0.1, 0.1, 0.1]);
    assert!((box_iou(&c45, &c, false) - 0.5).abs() < EPS);
    // Symmetric: the turns are multiples of 18°, so the closest total turn is 45 + 36 = 81°,
    // 9° off a quarter turn; the box is s(cos 9° + sin 9°) = s·√2·sin 54° wide in x and z,
    // IoU = 1 / (2 sin² 54°) = 4 / (3 + √5) = 3 − √5.
    assert!((box_iou(&c45, &c, true) - (3.0 - 5f64.sqrt())).abs() < EPS);

    // Disjoint boxes and boxes that only touch have IoU 0.
    let touching = pose(Matrix3::identity(), [0.1, 0.0, 1.0], [0.1, 0.1, 0.1]);
    assert_eq!(box_iou(&touching, &c, false), 0.0);
}

#[test]
fn one_perfect_prediction_scores_100_in_its_class_only() {
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Camera, cube())],
        vec![pred(Category::Camera, cube(), 0.9)],
    )]);
    assert_set(class(&m, Category::Camera), [100.0; 12], "camera");
    for c in [
        Category::Bottle,
        Category::Bowl,
        Category::Can,
        Category::Laptop,
        Category::Mug,
    ] {
        assert_set(class(&m, c), [0.0; 12], c.name());
    }
    // The mean is over all six categories.
    assert_set(&m.mean, [100.0 / 6.0; 12], "mean");
}

#[test]
fn bottle_turned_about_y_is_a_perfect_match_but_a_camera_is_not() {
    // A 6 × 20 × 6 cm box turned 37° about y. Symmetric: the best of the 20 turns leaves
    // 37 + 54 = 91°, 1° off a quarter turn: IoU = 1/(cos 1° + sin 1°)² = 0.9663 > 0.75,
    // and the y axes agree (0°): every metric 100.
    let g = pose(Matrix3::identity(), [0.0, 0.0, 1.0], [0.06, 0.2, 0.06]);
    let p = pose(about_y(37.0), [0.0, 0.0, 1.0], [0.06, 0.2, 0.06]);
    let (s, c) = 1f64.to_radians().sin_cos();
    assert!((box_iou(&p, &g, true) - 1.0 / (c + s).powi(2)).abs() < EPS);
    for category in [Category::Bottle, Category::Bowl, Category::Can] {
        let m = evaluate(&[frame(
            "f",
            vec![gt(category, g)],
            vec![pred(category, p, 1.0)],
        )]);
        assert_set(class(&m, category), [100.0; 12], category.name());
    }
    // As a camera: IoU = 1/(cos 37° + sin 37°)² = 1/(1 + sin 74°) = 0.5099 (25 and 50 only); the geodesic
    // error is 37°, so only the rotation-free 2cm and 5cm metrics hold.
    let (s, c) = 37f64.to_radians().sin_cos();
    assert!((box_iou(&p, &g, false) - 1.0 / (c + s).powi(2)).abs() < EPS);
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Camera, g)],
        vec![pred(Category::Camera, p, 1.0)],
    )]);
    let want = [
        100.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 100.0,
    ];
    assert_set(class(&m, Category::Camera), want, "camera");
}

#[test]
fn mug_is_symmetric_only_when_its_handle_is_not_visible() {
    // 12 × 10 × 6 cm, prediction turned 90° about y: its camera box is 6 × 10 × 12 cm,
    // overlap 6·10·6 = 360 cm³ of a union 720 + 720 − 360: IoU 1/3.
    let g = pose(Matrix3::identity(), [0.0, 0.0, 1.0], [0.12, 0.1, 0.06]);
    let p = pose(about_y(90.0), [0.0, 0.0, 1.0], [0.12, 0.1, 0.06]);
    let visible = GroundTruth {
        category: Category::Mug,
        pose: g,
        handle_visible: true,
    };
    let m = evaluate(&[frame("f", vec![visible], vec![pred(Category::Mug, p, 1.0)])]);
    // Handle visible: IoU 1/3 passes 25 only; 90° geodesic fails every rotation bound.
    let want = [
        100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 100.0,
    ];
    assert_set(class(&m, Category::Mug), want, "mug, handle visible");

    // Handle hidden: the 90° step gives IoU 1 and the y axes agree.
    let hidden = GroundTruth {
        handle_visible: false,
        ..visible
    };
    let m = evaluate(&[frame("f", vec![hidden], vec![pred(Category::Mug, p, 1.0)])]);
    assert_set(class(&m, Category::Mug), [100.0; 12], "mug, handle hidden");

    // handle_visible means nothing for other categories: a camera stays asymmetric.
    let cam = GroundTruth {
        category: Category::Camera,
        pose: g,
        handle_visible: false,
    };
    let m = evaluate(&[frame("f", vec![cam], vec![pred(Category::Camera, p, 1.0)])]);
    assert_set(
        class(&m, Category::Camera),
        want,
        "camera with handle_visible false",
    );
}

#[test]
fn duplicate_prediction_is_a_false_positive_and_pose_sees_only_iou_matches() {
    // A (0.9) is 3 cm off along x: overlap 7·10·10 cm³, union 2000 − 700: IoU 0.538.
    // B (0.8) is perfect. IoU 25/50: A takes the gt, B is a trailing false positive,
    // AP 1. IoU 75: A fails, B matches: ranking FP, TP, precision 0, 1/2, AP 1/2.
    // Pose: at IoU 10 % only A matched, so only A (0°, 3 cm) is scored: it passes the
    // 5 cm, 10 cm and 100 cm bounds and fails 2 cm; perfect B never counts.
    let a = pose(Matrix3::identity(), [0.03, 0.0, 1.0], [0.1, 0.1, 0.1]);
    assert!((box_iou(&a, &cube(), false) - 0.07 / 0.13).abs() < EPS);
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Camera, cube())],
        vec![
            pred(Category::Camera, a, 0.9),
            pred(Category::Camera, cube(), 0.8),
        ],
    )]);
    let want = [
        100.0, 100.0, 50.0, 0.0, 100.0, 0.0, 100.0, 100.0, 100.0, 100.0, 0.0, 100.0,
    ];
    assert_set(class(&m, Category::Camera), want, "camera");
    assert_eq!(m.counts[&Category::Camera].predictions, 2);
}

#[test]
fn frames_without_predictions_or_without_ground_truth() {
    // f1: gt + perfect prediction (0.9); f2: gt, nothing predicted; f3: a prediction
    // (0.5) with no gt; f4: empty. IoU: TP(0.9), FP(0.5) over 2 gts: precision 1, 1/2,
    // recall 1/2, 1/2: AP = 1/2 · 1 = 50. Pose: only f1's pair is IoU-matched: 100.
    let frames = [
        frame(
            "f1",
            vec![gt(Category::Laptop, cube())],
            vec![pred(Category::Laptop, cube(), 0.9)],
        ),
        frame("f2", vec![gt(Category::Laptop, cube())], vec![]),
        frame("f3", vec![], vec![pred(Category::Laptop, cube(), 0.5)]),
        frame("f4", vec![], vec![]),
    ];
    let m = evaluate(&frames);
    let mut want = [100.0; 12];
    want[..3].copy_from_slice(&[50.0; 3]);
    assert_set(class(&m, Category::Laptop), want, "laptop");
    assert_eq!(m.counts[&Category::Laptop].ground_truths, 2);
}

#[test]
fn classes_absent_from_a_frame_or_from_the_whole_set() {
    // Camera in one frame, mug in the other, each matched perfectly; a bowl predicted
    // where there is no bowl at all. Categories never annotated score 0 and count in the
    // mean (the release averages all six): mean = 200 / 6.
    let frames = [
        frame(
            "a",
            vec![gt(Category::Camera, cube())],
            vec![pred(Category::Camera, cube(), 0.7)],
        ),
        frame(
            "b",
            vec![gt(Category::Mug, cube())],
            vec![
                pred(Category::Mug, cube(), 0.6),
                pred(Category::Bowl, cube(), 0.9),
            ],
        ),
    ];
    let m = evaluate(&frames);
    assert_set(class(&m, Category::Camera), [100.0; 12], "camera");
    assert_set(class(&m, Category::Mug), [100.0; 12], "mug");
    assert_set(class(&m, Category::Bowl), [0.0; 12], "bowl");
    assert_set(&m.mean, [200.0 / 6.0; 12], "mean");
    let table = m.table();
    assert!(
        table.contains("no ground truth for bottle, bowl, can, laptop"),
        "{table}"
    );
}

#[test]
fn ranking_across_frames() {
    // Three frames with one can each; predictions 0.9 (perfect), 0.8 (1 m away) and 0.7
    // (perfect). IoU: TP, FP, TP over 3 gts: AP = 1/3·1 + 1/3·2/3 = 5/9. Pose: the far
    // prediction and its gt are not IoU-matched, so both are left out: 2 of 2, AP 100.
    let far = pose(Matrix3::identity(), [1.0, 0.0, 1.0], [0.1, 0.1, 0.1]);
    let frames = [
        frame(
            "1",
            vec![gt(Category::Can, cube())],
            vec![pred(Category::Can, cube(), 0.9)],
        ),
        frame(
            "2",
            vec![gt(Category::Can, cube())],
            vec![pred(Category::Can, far, 0.8)],
        ),
        frame(
            "3",
            vec![gt(Category::Can, cube())],
            vec![pred(Category::Can, cube(), 0.7)],
        ),
    ];
    let m = evaluate(&frames);
    let mut want = [100.0; 12];
    want[..3].copy_from_slice(&[500.0 / 9.0; 3]);
    assert_set(class(&m, Category::Can), want, "can");
}

#[test]
fn pose_bounds_as_in_the_release() {
    // A 3 m laptop box 1.2 m off along x: IoU = 1.8 / (2·3 − 1.8) = 0.43, so the pair
    // takes part in the pose metrics with 0° and 120 cm. "5°" and "10°" bound the
    // translation by 100 cm: they fail, as does every cm bound.
    let g = pose(Matrix3::identity(), [0.0, 0.0, 5.0], [3.0, 3.0, 3.0]);
    let p = pose(Matrix3::identity(), [1.2, 0.0, 5.0], [3.0, 3.0, 3.0]);
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Laptop, g)],
        vec![pred(Category::Laptop, p, 1.0)],
    )]);
    let want = [100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_set(class(&m, Category::Laptop), want, "laptop 120 cm off");
    // 0.9 m off: IoU 2.1/3.9 = 0.54; 90 cm is within 100 cm, so 5° and 10° hold.
    let p = pose(Matrix3::identity(), [0.9, 0.0, 5.0], [3.0, 3.0, 3.0]);
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Laptop, g)],
        vec![pred(Category::Laptop, p, 1.0)],
    )]);
    let want = [
        100.0, 100.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 100.0, 100.0, 0.0, 0.0,
    ];
    assert_set(class(&m, Category::Laptop), want, "laptop 90 cm off");
    // Rotation 7.5° about x, 1.5 cm off: passes 10° with any cm bound ≥ 2 and the cm
    // metrics, fails every 5° bound.
    let tilt = *Rotation3::from_axis_angle(&Vector3::x_axis(), 7.5f64.to_radians()).matrix();
    let p = pose(tilt, [0.015, 0.0, 1.0], [0.1, 0.1, 0.1]);
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Laptop, cube())],
        vec![pred(Category::Laptop, p, 1.0)],
    )]);
    let want = [
        100.0, 100.0, 0.0, 0.0, 0.0, 100.0, 100.0, 100.0, 0.0, 100.0, 100.0, 100.0,
    ];
    let iou = box_iou(&p, &cube(), false);
    assert!(iou > 0.5 && iou < 0.75, "tilted IoU {iou}");
    assert_set(class(&m, Category::Laptop), want, "laptop tilted");
}

#[test]
fn negative_scores_are_ignored() {
    // The perfect prediction scores −1 and is dropped (the release drops detections
    // below its score threshold 0): the gt is missed, AP 0. In the second frame a −1
    // false positive is dropped too, leaving the true positive alone: with both frames,
    // IoU: TP over 2 gts, AP 50; pose: only the second frame's pair is IoU-matched, 100.
    let frames = [
        frame(
            "1",
            vec![gt(Category::Bowl, cube())],
            vec![pred(Category::Bowl, cube(), -1.0)],
        ),
        frame(
            "2",
            vec![gt(Category::Bowl, cube())],
            vec![
                pred(Category::Bowl, cube(), 0.4),
                pred(Category::Bowl, cube(), -1.0),
            ],
        ),
    ];
    let m = evaluate(&frames[..1]);
    assert_set(class(&m, Category::Bowl), [0.0; 12], "bowl, only −1");
    assert_eq!(m.ignored_predictions, 1);
    let m = evaluate(&frames);
    let mut want = [100.0; 12];
    want[..3].copy_from_slice(&[50.0; 3]);
    assert_set(class(&m, Category::Bowl), want, "bowl");
    assert_eq!(m.ignored_predictions, 2);
    assert!(m
        .table()
        .contains("predictions ignored for a negative score: 2"));
}

#[test]
fn greedy_matching_in_score_order() {
    // Two 10 cm cans 6 cm apart along x (G1 at x = 0, G2 at x = 0.06); P1 (0.9) at
    // x = 0.045, P2 (0.8) at x = 0.07. Boxes d apart along x have IoU (0.1 − d)/(0.1 + d):
    // P1–G1 0.055/0.145 = 0.38, P1–G2 0.085/0.115 = 0.74, P2–G2 0.09/0.11 = 0.82,
    // P2–G1 0.03/0.17 = 0.18. P1 first takes its best, G2; P2 is left G1 at 0.18: at
    // IoU 25 and 50 P2 is a false positive although P1→G1, P2→G2 would match both:
    // TP, FP over 2 gts: AP 1/2. IoU 75: P1 fails, P2 takes G2: FP, TP: precision 1/2
    // at recall 1/2: AP 1/4.
    // Pose: at IoU 10 % P1→G2 and P2→G1 (0.18 > 0.1), both kept. Errors: P1–G1 4.5 cm,
    // P1–G2 1.5 cm, P2–G1 7 cm, P2–G2 1 cm. Within 2 or 5 cm: P1 takes G2, P2 finds G2
    // taken and G1 too far: AP 1/2. Within 10 cm (or 100): P2 takes G1: AP 1.
    let at = |x: f64| pose(Matrix3::identity(), [x, 0.0, 1.0], [0.1, 0.1, 0.1]);
    let frames = [frame(
        "f",
        vec![gt(Category::Can, at(0.0)), gt(Category::Can, at(0.06))],
        vec![
            pred(Category::Can, at(0.045), 0.9),
            pred(Category::Can, at(0.07), 0.8),
        ],
    )];
    assert!((box_iou(&at(0.045), &at(0.06), false) - 0.085 / 0.115).abs() < EPS);
    assert!((box_iou(&at(0.07), &at(0.0), false) - 3.0 / 17.0).abs() < EPS);
    let m = evaluate(&frames);
    let want = [
        50.0, 50.0, 25.0, 50.0, 50.0, 50.0, 50.0, 100.0, 100.0, 100.0, 50.0, 50.0,
    ];
    assert_set(class(&m, Category::Can), want, "can");
}

#[test]
fn json_output_has_the_issue_shape() {
    let m = evaluate(&[frame(
        "f",
        vec![gt(Category::Camera, cube())],
        vec![pred(Category::Camera, cube(), 0.9)],
    )]);
    let v: serde_json::Value = serde_json::to_value(&m).unwrap();
    let obj = v.as_object().unwrap();
    assert_eq!(obj.keys().collect::<Vec<_>>(), ["mean", "per_class"]);
    let keys: Vec<&str> = v["mean"]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    let mut want = georef::eval::METRIC_NAMES.to_vec();
    want.sort();
    let mut got = keys.clone();
    got.sort();
    assert_eq!(got, want);
    let classes: Vec<&str> = v["per_class"]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    let mut all: Vec<&str> = Category::ALL.iter().map(|c| c.name()).collect();
    all.sort();
    let mut classes_sorted = classes.clone();
    classes_sorted.sort();
    assert_eq!(classes_sorted, all);
    assert_eq!(v["per_class"]["camera"]["5deg2cm"], 100.0);
    assert!((v["mean"]["10deg10cm"].as_f64().unwrap() - 100.0 / 6.0).abs() < 1e-9);
}

#[test]
fn compact_table_has_one_row_of_means_per_result() {
    let perfect = evaluate(&[frame(
        "f",
        vec![gt(Category::Camera, cube())],
        vec![pred(Category::Camera, cube(), 0.9)],
    )]);
    let missed = evaluate(&[frame("f", vec![gt(Category::Camera, cube())], vec![])]);
    let text = georef::eval::table_rows(&[("initial", &missed), ("iter 1", &perfect)]);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3, "{text}");
    assert!(lines[0].contains("IoU50") && lines[0].contains("5cm"));
    let initial: Vec<&str> = lines[1].split_whitespace().collect();
    assert_eq!(initial[0], "initial");
    assert!(initial[1..].iter().all(|v| *v == "0.0"), "{}", lines[1]);
    assert!(lines[2].starts_with("iter 1"));
    // 100 / 6 in every column.
    assert_eq!(
        lines[2].split_whitespace().filter(|v| *v == "16.7").count(),
        12,
        "{}",
        lines[2]
    );
}
