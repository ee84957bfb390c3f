//! Training from recorded bags: the REAL275-layout fixture converted in ground-truth-only
//! mode plus a rendered bag fine-tune a model whose held-out loss on a third bag drops,
//! and whose checkpoint reloads to the same held-out loss; broken inputs are counted
//! and skipped, a validation bag that is a training bag is refused.

use georef::bag::{BagWriter, Qos};
use georef::frame::{ground_truth_message, GroundTruthObject, TOPIC_CAMERA_INFO, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use georef::geometry::{Camera, PoseEstimate};
use georef::msgs::builtin_interfaces::Time;
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray};
use georef::msgs::pointcloud::encode_xyz;
use georef::msgs::sensor_msgs::CameraInfo;
use georef::msgs::std_msgs::Header;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::train::bags::{BagSet, SkipReason};
use georef::train::trainer::SampleSource;
use nalgebra::{Matrix3, Point3, Vector3};
use rand::SeedableRng;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn args(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn georef(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef")).args(args).current_dir(dir).output().unwrap()
}

fn ok(out: Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    err + &String::from_utf8_lossy(&out.stdout)
}

fn fixture() -> PathBuf {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/real275_mini").into()
}

/// Smaller than `compact`, so a dev-profile iteration takes well under a second.
const TINY: &str = r#"{"num_points": 64, "neighbors": 10, "supports": 7, "p_mat_conv1": 8, "p_mat_conv2": 16,
 "p_mat_conv3": 32, "p_mat_fc1": 32, "p_mat_fc2": 16, "hs_conv_1": 8, "f_mat_conv1": 8, "f_mat_conv2": 16,
 "f_mat_conv3": 32, "f_mat_fc1": 32, "f_mat_fc2": 16, "hs_conv_2": 16, "conv3": 16, "conv4": 32, "head_dim": 16,
 "head_groups": 4, "gn_eps": 1e-5}"#;

/// The held-out loss of a run's last evaluation.
fn last_eval_loss(run: &Path) -> f64 {
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    let last = log.lines().map(|l| serde_json::from_str::<Value>(l).unwrap()).filter(|r| r["kind"] == "eval").last().unwrap();
    let loss = last["report"]["loss"].as_array().unwrap();
    loss.last().unwrap()["total"].as_f64().unwrap()
}

#[test]
fn fine_tuning_on_a_converted_real275_bag_and_a_rendered_one_lowers_the_held_out_loss() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let real = dir.join("real_gt.mcap");
    let root = fixture().join("REAL");
    // The fixture holds test frames only: converted as the train split is (ground truth only).
    let out = ok(georef(
        &["convert-real275", "--split", "train", "--root", &s(&root), "--list", &s(&root.join("test_list.txt")), "--out", &s(&real)],
        dir,
    ));
    assert!(out.contains("frames: 3 converted of 3 listed, 0 skipped"), "{out}");
    let rendered = dir.join("rendered.mcap");
    ok(georef(&["synth", "--split", "train", "--frames", "3", "--seed", "3", "--out", &s(&rendered)], dir));
    let val = dir.join("val.mcap");
    ok(georef(&["synth", "--split", "train", "--frames", "2", "--seed", "9", "--out", &s(&val)], dir));

    // Every instance the fixture's masks show is a sample; the ghost of the meta file is not.
    let set = BagSet::open(std::slice::from_ref(&real)).unwrap();
    let r = &set.reports()[0];
    assert!(r.skipped.is_empty(), "{:?}", r.skipped);
    assert!(r.samples >= 6, "{r:?}");
    assert_eq!(r.cameras, vec![[591.0125, 590.16775]]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for _ in 0..5 {
        let s = set.draw(&mut rng).unwrap();
        let near = s.points.iter().filter(|p| (p.coords.cast::<f64>() - s.gt.translation).norm() < s.gt.size.norm()).count();
        assert!(near * 10 >= s.points.len() * 9, "a ground-truth cloud lies on its object: {near} of {}", s.points.len());
    }

    let cfg = dir.join("tiny.json");
    std::fs::write(&cfg, TINY).unwrap();
    let common = |out: &Path, iterations: &str| -> Vec<String> {
        [
            "train", "--out", &s(out), "--model-config", &s(&cfg), "--bags", &s(&real), &s(&rendered), "--validate", &s(&val),
            "--batch", "4", "--iterations", iterations, "--checkpoint-every", iterations, "--steps", "2", "--step-warmup", "0",
            "--warmup", "1", "--log-every", "1", "--seed", "5",
        ]
        .map(String::from)
        .to_vec()
    };
    let base = dir.join("base");
    let log = ok(georef(&args(&common(&base, "2")), dir));
    assert!(log.contains("training bag") && log.contains("validation bag"), "{log}");
    assert!(log.contains("drawn from bag"), "{log}");
    let record: Value = serde_json::from_str(&std::fs::read_to_string(base.join("data.json")).unwrap()).unwrap();
    assert_eq!(record["bags"].as_array().unwrap().len(), 2);
    assert_eq!(record["bags"][0]["samples"].as_u64().unwrap(), r.samples as u64);

    let tuned = dir.join("tuned");
    let mut a = common(&tuned, "16");
    a.extend(["--init-from".into(), s(&base.join("best"))]);
    ok(georef(&args(&a), dir));
    let (before, after) = (last_eval_loss(&base), last_eval_loss(&tuned));
    assert!(after < 0.9 * before, "held-out loss {before:.4} -> {after:.4}");

    // The fine-tuned checkpoint reloads to the same weights: a step at a negligible rate
    // evaluates to the same held-out loss.
    let again = dir.join("again");
    let mut a = common(&again, "1");
    a.extend(["--init-from".into(), s(&tuned.join("best")), "--lr".into(), "1e-12".into()]);
    ok(georef(&args(&a), dir));
    let reloaded = last_eval_loss(&again);
    let best: Value = serde_json::from_str(&std::fs::read_to_string(tuned.join("best/state.json")).unwrap()).unwrap();
    let best = best["best_score"].as_f64().unwrap();
    assert!((reloaded - best).abs() <= 1e-4 * best, "reloaded {reloaded} vs saved {best}");

    // Held-out discipline: a validation bag that is a training bag (here by a hard link) is refused.
    let link = dir.join("same.mcap");
    std::fs::hard_link(&real, &link).unwrap();
    let mut a = common(&dir.join("refused"), "1");
    let v = a.iter().position(|x| x == "--validate").unwrap();
    a[v + 1] = s(&link);
    let out = georef(&args(&a), dir);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("does not train on"), "{}", String::from_utf8_lossy(&out.stderr));
}

fn header(sec: i32) -> Header {
    Header { stamp: Time { sec, nanosec: 0 }, frame_id: "cam".into() }
}

fn truth(id: &str, class: &str, z: f64, size: f64) -> GroundTruthObject {
    GroundTruthObject {
        id: id.into(),
        class: class.into(),
        estimate: PoseEstimate { rotation: Matrix3::identity(), translation: Vector3::new(0.0, 0.0, z), size: Vector3::repeat(size) },
        handle_visible: None,
    }
}

/// A 50-point cloud around (0, 0, z).
fn cloud(id: &str, sec: i32, z: f32) -> ObjectCloud {
    let pts: Vec<Point3<f32>> = (0..50).map(|i| Point3::new(0.001 * (i % 7) as f32, 0.001 * (i % 5) as f32, z)).collect();
    ObjectCloud { id: id.into(), cloud: encode_xyz(header(sec), &pts) }
}

#[test]
fn bags_with_missing_truth_mismatched_ids_or_broken_clouds_are_skipped_with_reasons() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("mixed.mcap");
    // Small chunks, so a frame's clouds and its ground truth land in different chunks.
    let mut w = BagWriter::with_chunk_size(std::fs::File::create(&path).unwrap(), 2048).unwrap();
    w.add_topic::<CameraInfo>(TOPIC_CAMERA_INFO, &Qos::default()).unwrap();
    w.add_topic::<ObjectCloudArray>(TOPIC_OBJECT_CLOUDS, &Qos::default()).unwrap();
    w.add_topic::<Detection3DArray>(TOPIC_GROUND_TRUTH, &Qos::default()).unwrap();
    let t = |sec: i32| sec as u64 * 1_000_000_000;
    w.write(TOPIC_CAMERA_INFO, t(1), &CameraInfo::from_camera(header(1), &Camera::REAL275)).unwrap();
    // Frame 1: no ground truth at all.
    w.write(TOPIC_OBJECT_CLOUDS, t(1), &ObjectCloudArray { header: header(1), clouds: vec![cloud("a", 1, 0.6), cloud("b", 1, 0.6)] })
        .unwrap();
    // Frame 2: good "a", "b" without truth (mismatched id), a truncated cloud, a cloud far
    // from its truth, a truth with a negative size, one of an unknown class.
    let mut broken = cloud("c", 2, 0.6);
    broken.cloud.data.truncate(7);
    let clouds = vec![cloud("a", 2, 0.6), cloud("b", 2, 0.6), broken, cloud("d", 2, 1.5), cloud("e", 2, 0.6), cloud("f", 2, 0.6)];
    w.write(TOPIC_OBJECT_CLOUDS, t(2), &ObjectCloudArray { header: header(2), clouds }).unwrap();
    let gts = [
        truth("a", "mug", 0.6, 0.1),
        truth("x", "mug", 0.6, 0.1),
        truth("c", "bowl", 0.6, 0.1),
        truth("d", "can", 0.6, 0.1),
        truth("e", "can", 0.6, -0.1),
        truth("f", "teapot", 0.6, 0.1),
    ];
    let gt = Detection3DArray { header: header(2), detections: gts.iter().map(|g| ground_truth_message(&header(2), g)).collect() };
    w.write(TOPIC_GROUND_TRUTH, t(2), &gt).unwrap();
    w.finish().unwrap();
    let set = BagSet::open(std::slice::from_ref(&path)).unwrap();
    let r = &set.reports()[0];
    let count = |k| r.skipped.get(&k).copied().unwrap_or(0);
    assert_eq!(r.samples, 1, "{r:?}");
    assert_eq!(count(SkipReason::NoGroundTruth), 2);
    assert_eq!(count(SkipReason::IdMismatch), 1);
    assert_eq!(count(SkipReason::BrokenCloud), 1);
    assert_eq!(count(SkipReason::CloudAwayFromTruth), 1);
    assert_eq!(count(SkipReason::BadGroundTruth), 2);
    assert_eq!(r.truth_without_cloud, 1, "the truth of id x has no cloud");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let s = set.draw(&mut rng).unwrap();
    assert_eq!((s.category, s.points.len(), s.symmetric), (georef::geometry::Category::Mug, 50, false));

    // The same kind of frame in a rosbag2 directory (metadata.yaml + MCAP) is read too.
    let rosbag2 = tmp.path().join("rosbag2_dir");
    let mut w = BagWriter::create_dir(&rosbag2).unwrap();
    w.add_topic::<ObjectCloudArray>(TOPIC_OBJECT_CLOUDS, &Qos::default()).unwrap();
    w.add_topic::<Detection3DArray>(TOPIC_GROUND_TRUTH, &Qos::default()).unwrap();
    w.write(TOPIC_OBJECT_CLOUDS, t(2), &ObjectCloudArray { header: header(2), clouds: vec![cloud("a", 2, 0.6)] }).unwrap();
    let one = Detection3DArray { header: header(2), detections: vec![ground_truth_message(&header(2), &gts[0])] };
    w.write(TOPIC_GROUND_TRUTH, t(2), &one).unwrap();
    w.finish().unwrap();
    let dir_set = BagSet::open(std::slice::from_ref(&rosbag2)).unwrap();
    assert_eq!((dir_set.len(), dir_set.reports()[0].files.len()), (1, 1));

    // A bag with no usable sample is a clear error, not a panic or an empty run.
    let empty = tmp.path().join("empty.mcap");
    let mut w = BagWriter::create(&empty).unwrap();
    w.add_topic::<ObjectCloudArray>(TOPIC_OBJECT_CLOUDS, &Qos::default()).unwrap();
    w.write(TOPIC_OBJECT_CLOUDS, t(1), &ObjectCloudArray { header: header(1), clouds: vec![cloud("a", 1, 0.6)] }).unwrap();
    w.finish().unwrap();
    let err = BagSet::open(&[empty.clone()]).err().unwrap();
    assert!(err.to_string().contains("no usable sample"), "{err}");
    // Through the CLI: a run on both trains on the one sample, with the reasons in its log.
    let cfg = tmp.path().join("tiny.json");
    std::fs::write(&cfg, TINY).unwrap();
    let (e, p, c) = (empty.to_str().unwrap(), path.to_str().unwrap(), cfg.to_str().unwrap());
    let log = ok(georef(
        &["train", "--out", "run", "--model-config", c, "--bags", e, p, "--iterations", "1", "--batch", "2", "--steps", "1", "--held-out-frames", "1"],
        tmp.path(),
    ));
    assert!(log.contains("no_ground_truth 2, id_mismatch 1, bad_ground_truth 2, broken_cloud 1, cloud_away_from_truth 1"), "{log}");
    assert!(log.contains("contributes no sample"), "{log}");
}
