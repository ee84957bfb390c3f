//! The converter's frames on the mini REAL275 fixture agree with its `expected.json`,
//! and damaged copies of the fixture skip exactly the damaged frames.

use std::path::{Path, PathBuf};

use georef::real275::convert::Frame;
use georef::real275::dataset::{convert, ConvertError, Options, Summary};
use serde_json::Value;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/real275_mini");

fn options(root: &Path) -> Options {
    Options::new(root.join("REAL"), root.join("test_init_poses/init_pose_spd_nocs_real.json"))
}

fn run(opts: &Options) -> (Vec<Frame>, Summary) {
    let mut frames = Vec::new();
    let summary = convert(
        opts,
        |f| {
            frames.push(f.clone());
            Ok::<(), std::convert::Infallible>(())
        },
        |_, _| {},
    )
    .unwrap();
    (frames, summary)
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(format!("{FIXTURE}/expected.json")).unwrap()).unwrap()
}

fn assert_close(a: f64, b: &Value, what: &str) {
    let b = b.as_f64().unwrap();
    assert!((a - b).abs() <= 1e-6, "{what}: {a} vs {b}");
}

fn mat(m: &nalgebra::Matrix3<f64>, j: &Value, what: &str) {
    for r in 0..3 {
        for c in 0..3 {
            assert_close(m[(r, c)], &j[r][c], what);
        }
    }
}

fn vec3(v: &nalgebra::Vector3<f64>, j: &Value, what: &str) {
    for i in 0..3 {
        assert_close(v[i], &j[i], what);
    }
}

#[test]
fn fixture_frames_match_expected_json() {
    let (frames, summary) = run(&options(Path::new(FIXTURE)));
    let exp = expected();
    let ef = exp["frames"].as_object().unwrap();
    assert_eq!(frames.len(), ef.len());
    assert!(summary.skipped.is_empty(), "{summary}");
    assert_eq!(summary.meta_absent, 3, "one ghost instance per meta file");
    assert_eq!(summary.bad_rotations, 0);
    for f in &frames {
        let key = f.key.to_string();
        let e = &ef[&key];
        let intr: Vec<f64> = exp["intrinsics"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert_eq!([f.camera.fx, f.camera.fy, f.camera.cx, f.camera.cy].to_vec(), intr);
        assert_eq!((f.camera.width, f.camera.height), (640, 480));
        assert_eq!(f.ground_truth.len() as u64, e["num_ground_truth"].as_u64().unwrap(), "{key}");
        let ed = e["detections"].as_array().unwrap();
        assert_eq!(f.detections.len(), ed.len(), "{key}");
        for (k, (d, x)) in f.detections.iter().zip(ed).enumerate() {
            let what = format!("{key}/{k}");
            assert_eq!(d.id, what);
            assert_eq!(d.category().unwrap().name(), x["class"].as_str().unwrap(), "{what}");
            assert_eq!(d.points.len() as u64, x["num_points"].as_u64().unwrap(), "{what}");
            assert_close(d.score, &x["score"], &what);
            if x.get("false_positive").and_then(Value::as_bool) == Some(true) {
                assert_eq!(d.ground_truth, None, "{what} is a false positive");
                continue;
            }
            mat(&d.pose.rotation, &x["init_rotation"], &what);
            vec3(&d.pose.translation, &x["init_translation"], &what);
            vec3(&d.pose.size, &x["init_size"], &what);
            let g = &f.ground_truth[d.ground_truth.unwrap_or_else(|| panic!("{what} unpaired"))];
            assert_eq!(g.category(), d.category());
            mat(&g.pose.rotation, &x["gt_rotation"], &what);
            vec3(&g.pose.translation, &x["gt_translation"], &what);
            vec3(&g.pose.size, &x["gt_size"], &what);
            assert_eq!(g.handle_visible, x["handle_visible"].as_bool().unwrap(), "{what}");
        }
        // Points lie inside the detection's depth range and back-project onto the image.
        for d in &f.detections {
            for p in &d.points {
                assert!(p[2] > 0.0 && p.iter().all(|c| c.is_finite()));
                let u = p[0] as f64 * f.camera.fx / p[2] as f64 + f.camera.cx;
                let v = p[1] as f64 * f.camera.fy / p[2] as f64 + f.camera.cy;
                assert!((-0.5..640.0).contains(&u) && (-0.5..480.0).contains(&v));
                assert!((u - u.round()).abs() < 1e-3 && (v - v.round()).abs() < 1e-3, "pixel centres");
            }
        }
    }
    assert_eq!(summary.frames_converted, 3);
    assert_eq!(summary.detections, 15);
    assert_eq!(summary.false_positives, 3);
    assert_eq!(summary.ground_truth, 12);
    let total: u64 = ef.values().flat_map(|e| e["detections"].as_array().unwrap()).map(|d| d["num_points"].as_u64().unwrap()).sum();
    assert_eq!(summary.points, total);
}

#[test]
fn scene_filter_limit_and_intrinsics_override() {
    let mut o = options(Path::new(FIXTURE));
    o.scenes = vec![2];
    let (frames, s) = run(&o);
    assert_eq!(frames.iter().map(|f| f.key.to_string()).collect::<Vec<_>>(), vec!["scene_2/0000"]);
    assert_eq!(s.frames_listed, 1);
    let mut o = options(Path::new(FIXTURE));
    o.limit = Some(2);
    o.intrinsics = [600.0, 600.0, 320.0, 240.0];
    let (frames, _) = run(&o);
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0].camera.fx, 600.0);
    // The same pixels back-project differently, the count is unchanged.
    let (base, _) = run(&options(Path::new(FIXTURE)));
    assert_eq!(frames[0].detections[0].points.len(), base[0].detections[0].points.len());
    assert_ne!(frames[0].detections[0].points[0], base[0].detections[0].points[0]);
}

/// A writable copy of the fixture.
fn copy_fixture() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            let target = to.join(e.file_name());
            if e.file_type().unwrap().is_dir() {
                copy(&e.path(), &target);
            } else {
                std::fs::copy(e.path(), &target).unwrap();
                let mut perm = std::fs::metadata(&target).unwrap().permissions();
                #[allow(clippy::permissions_set_readonly_false)]
                perm.set_readonly(false);
                std::fs::set_permissions(&target, perm).unwrap();
            }
        }
    }
    let root = dir.path().join("real275_mini");
    copy(Path::new(FIXTURE), &root);
    (dir, root)
}

#[test]
fn damaged_frames_are_skipped_with_reasons_and_the_rest_converted() {
    let (_dir, root) = copy_fixture();
    let scenes = root.join("REAL/real_test");
    let mut list = std::fs::read_to_string(root.join("REAL/test_list.txt")).unwrap();
    // 1. scene_1/0000: missing depth file.
    std::fs::remove_file(scenes.join("scene_1/0000_depth.png")).unwrap();
    // 2. scene_1/0001: corrupt mask PNG (valid signature, garbage after).
    let png = std::fs::read(scenes.join("scene_1/0001_mask.png")).unwrap();
    std::fs::write(scenes.join("scene_1/0001_mask.png"), &png[..png.len() / 3]).unwrap();
    // 3. scene_2/0000 stays intact. 4-5: two more frames made from copies of it.
    for f in ["depth.png", "mask.png", "meta.txt", "label.pkl", "color.png"] {
        std::fs::copy(scenes.join(format!("scene_2/0000_{f}")), scenes.join(format!("scene_2/0001_{f}"))).unwrap();
        std::fs::copy(scenes.join(format!("scene_2/0000_{f}")), scenes.join(format!("scene_2/0002_{f}"))).unwrap();
    }
    list.push_str("real_test/scene_2/0001\nreal_test/scene_2/0002\n");
    std::fs::write(root.join("REAL/test_list.txt"), list).unwrap();
    // scene_2/0001: a label pickle with a global outside the subset.
    let bad_pickle = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/real275/label_unknown_global.pkl")).unwrap();
    std::fs::write(scenes.join("scene_2/0001_label.pkl"), bad_pickle).unwrap();
    // scene_2/0002: an RLE whose size disagrees with the image.
    let init_path = root.join("test_init_poses/init_pose_spd_nocs_real.json");
    let mut init: Value = serde_json::from_str(&std::fs::read_to_string(&init_path).unwrap()).unwrap();
    let mut s2 = init["scene_2/0000"].clone();
    s2[1]["segmentation"]["size"] = serde_json::json!([480, 600]);
    init["scene_2/0002"] = s2;
    init["scene_2/0001"] = init["scene_2/0000"].clone();
    // scene_2/0000 stays convertible, with one initial "rotation" that is a scaling.
    init["scene_2/0000"][0]["pose_est"] = serde_json::json!([[2.0, 0.0, 0.0, 0.1], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]]);
    std::fs::write(&init_path, serde_json::to_string(&init).unwrap()).unwrap();

    let (frames, summary) = run(&options(&root));
    assert_eq!(frames.iter().map(|f| f.key.to_string()).collect::<Vec<_>>(), vec!["scene_2/0000"]);
    assert_eq!(summary.frames_listed, 5);
    assert_eq!(summary.frames_converted, 1);
    let reasons: Vec<(&str, &str)> = summary.skipped.iter().map(|s| (s.frame.as_str(), s.reason.as_str())).collect();
    assert_eq!(reasons.len(), 4, "{summary}");
    assert_eq!(reasons[0].0, "scene_1/0000");
    assert!(reasons[0].1.contains("0000_depth.png") && reasons[0].1.contains("No such file"), "{}", reasons[0].1);
    assert_eq!(reasons[1].0, "scene_1/0001");
    assert!(reasons[1].1.contains("0001_mask.png"), "{}", reasons[1].1);
    assert_eq!(reasons[2].0, "scene_2/0001");
    assert!(reasons[2].1.contains("0001_label.pkl") && reasons[2].1.contains("unsupported pickle global datetime.date"), "{}", reasons[2].1);
    assert_eq!(reasons[3].0, "scene_2/0002");
    assert!(reasons[3].1.contains("initial detection 1") && reasons[3].1.contains("RLE size 480x600 does not match the image's 480x640"), "{}", reasons[3].1);
    let text = summary.to_string();
    assert!(text.contains("frames: 1 converted of 5 listed, 4 skipped"), "{text}");
    assert!(text.contains("skipped scene_2/0002: "), "{text}");
    assert_eq!(summary.bad_rotations, 1);
    assert!(text.contains("not rotations (written as the nearest one): 1"), "{text}");
}

#[test]
fn unusable_inputs_as_a_whole_are_errors() {
    let (_dir, root) = copy_fixture();
    let mut o = options(&root);
    o.list = Some(root.join("nope.txt"));
    let r = convert(&o, |_| Ok::<(), std::convert::Infallible>(()), |_, _| {});
    assert!(matches!(r, Err(ConvertError::Dataset(_))));
    std::fs::write(root.join("REAL/test_list.txt"), "real_test/scene_1/0000\nnot a frame\n").unwrap();
    let err = convert(&options(&root), |_| Ok::<(), std::convert::Infallible>(()), |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("line 2"), "{err}");
    std::fs::write(root.join("REAL/test_list.txt"), "real_test/scene_1/0000\n").unwrap();
    std::fs::write(root.join("test_init_poses/init_pose_spd_nocs_real.json"), "{\"scene_1/0000\": [").unwrap();
    let err = convert(&options(&root), |_| Ok::<(), std::convert::Infallible>(()), |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("init_pose_spd_nocs_real.json"), "{err}");
}

#[test]
fn three_channel_depth_encoding_converts_identically() {
    let (_dir, root) = copy_fixture();
    let path = root.join("REAL/real_test/scene_1/0000_depth.png");
    let grey = image::open(&path).unwrap().into_luma16();
    // The NOCS encoding (as OpenCV writes BGR): green high byte, red low byte, 32001 = none.
    let rgb = image::RgbImage::from_fn(grey.width(), grey.height(), |u, v| {
        let d = match grey.get_pixel(u, v).0[0] {
            0 => 32001u16,
            d => d,
        };
        image::Rgb([(d & 0xff) as u8, (d >> 8) as u8, 77])
    });
    rgb.save(&path).unwrap();
    let (frames, summary) = run(&options(&root));
    assert!(summary.skipped.is_empty(), "{summary}");
    let (base, _) = run(&options(Path::new(FIXTURE)));
    assert_eq!(frames, base);
}
