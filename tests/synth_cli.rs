//! `georef synth` end to end: the bag it writes is reproducible, holds only the asked
//! split's instances, agrees with the library's frames, and bad options are refused
//! with a message naming them.

use georef::bag::BagReader;
use georef::frame::{parse_detection, parse_ground_truth, TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_OBJECT_CLOUDS};
use georef::msgs::georef_msgs::ObjectCloudArray;
use georef::msgs::pointcloud::decode_xyz;
use georef::msgs::sensor_msgs::CameraInfo;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::synth::{ModelLibrary, SceneConfig, SceneGenerator, Split};
use std::path::Path;
use std::process::{Command, Output};

const MODELS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/nocs_models");

fn synth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef")).arg("synth").args(["--models", MODELS]).args(args).output().unwrap()
}

fn write_bag(dir: &Path, name: &str, split: &str, seed: &str) -> std::path::PathBuf {
    let out = dir.join(name);
    let o = synth(&["--split", split, "--frames", "3", "--seed", seed, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

#[test]
fn the_same_seed_writes_the_same_bytes_and_another_seed_other_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let a = std::fs::read(write_bag(dir.path(), "a.mcap", "test", "5")).unwrap();
    let b = std::fs::read(write_bag(dir.path(), "b.mcap", "test", "5")).unwrap();
    let c = std::fs::read(write_bag(dir.path(), "c.mcap", "test", "6")).unwrap();
    assert!(a == b, "two runs with seed 5 differ");
    assert!(a != c);
}

#[test]
fn a_bag_holds_its_splits_instances_and_the_librarys_frames() {
    let lib = ModelLibrary::load(Path::new(MODELS)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (split, name) in [(Split::Test, "test"), (Split::Train, "train")] {
        let path = write_bag(dir.path(), &format!("{name}.mcap"), name, "2");
        let gen = SceneGenerator::new(&lib, SceneConfig { split, seed: 2, ..SceneConfig::default() }).unwrap();
        let (mut gts, mut dets, mut clouds, mut infos) = (Vec::new(), Vec::new(), Vec::new(), 0);
        for m in BagReader::open(&path).unwrap() {
            let m = m.unwrap();
            match m.topic() {
                TOPIC_GROUND_TRUTH => gts.push(m.decode::<Detection3DArray>().unwrap()),
                TOPIC_DETECTIONS => dets.push(m.decode::<Detection3DArray>().unwrap()),
                TOPIC_OBJECT_CLOUDS => clouds.push(m.decode::<ObjectCloudArray>().unwrap()),
                _ => {
                    assert_eq!(m.decode::<CameraInfo>().unwrap().camera().unwrap(), georef::geometry::Camera::REAL275);
                    infos += 1;
                }
            }
        }
        assert_eq!((gts.len(), dets.len(), clouds.len(), infos), (3, 3, 3, 3));
        for (i, ((gt, det), cl)) in gts.iter().zip(&dets).zip(&clouds).enumerate() {
            let frame = gen.frame(i as u64);
            let (truth, failures) = parse_ground_truth(gt);
            assert!(failures.is_empty());
            assert_eq!(truth.len(), frame.objects.len());
            for ((t, o), (d, c)) in truth.iter().zip(&frame.objects).zip(det.detections.iter().zip(&cl.clouds)) {
                // Every size is that of an instance of the bag's split, never the other's.
                let owner: Vec<_> = lib.models().iter().filter(|m| (m.size - t.estimate.size).norm() < 1e-9).collect();
                assert_eq!(owner.len(), 1, "size {:?}", t.estimate.size);
                assert_eq!(owner[0].split, split, "{} in a {split} bag", owner[0].name);
                assert_eq!(owner[0].name, o.instance);
                assert_eq!(t.handle_visible, o.handle_visible);
                assert!((t.estimate.translation - o.gt.translation).norm() < 1e-12);
                assert!((t.estimate.rotation - o.gt.rotation).amax() < 1e-9);
                let p = parse_detection(d).unwrap();
                assert_eq!((p.id.as_str(), c.id.as_str()), (t.id.as_str(), t.id.as_str()));
                assert_eq!(p.class, o.category.name());
                assert!((p.estimate.translation - o.initial.translation).norm() < 1e-12);
                assert_eq!(decode_xyz(&c.cloud).unwrap(), o.points);
            }
        }
    }
}

#[test]
fn malformed_options_are_refused_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    let out = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--split", "val", "--frames", "2", "--out", out], "unknown split"),
        (vec!["--split", "test", "--frames", "0", "--out", out], "--frames 0"),
        (vec!["--split", "test", "--frames", "many", "--out", out], "many"),
        (vec!["--split", "test", "--frames", "2"], "--out"),
        (vec!["--split", "test", "--frames", "2", "--out", out, "--distance-min", "1.5"], "distance range"),
        (vec!["--split", "test", "--frames", "2", "--out", out, "--objects-min", "9"], "objects per frame"),
        (vec!["--split", "test", "--frames", "2", "--out", out, "--dropout", "1.5"], "dropout"),
        (vec!["--split", "test", "--frames", "2", "--out", out, "--rot-median-deg=-3"], "rot_median_deg"),
        (vec!["--split", "test", "--frames", "2", "--out", out, "--no-noise", "--dropout", "0.1"], "--no-noise"),
        (vec!["--split", "test", "--frames", "2", "--out", "/nonexistent/dir/x.mcap"], "/nonexistent/dir/x.mcap"),
    ];
    for (args, word) in cases {
        let o = synth(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.contains(word), "{args:?}: {err:?} should mention {word:?}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["synth", "--models", "/nonexistent", "--split", "test", "--frames", "1", "--out", out])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("/nonexistent"), "{err}");
}
