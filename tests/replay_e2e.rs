//! `georef replay` end to end on small bags built here from the shared object models
//! (rendered by the synth module: model points posed into a camera, segmented clouds,
//! noisy initial estimates), with the parity fixture's weights; and on malformed input.

mod bag_support;

use candle_core::Device;
use georef::bag::{BagMessage, BagReader, BagWriter};
use georef::frame::{
    detection_message, ground_truth_message, parse_detection, GroundTruthObject, TOPIC_CAMERA_INFO,
    TOPIC_DETECTIONS, TOPIC_GROUND_TRUTH, TOPIC_MARKERS, TOPIC_OBJECT_CLOUDS, TOPIC_REFINED,
    TOPIC_STATUS,
};
use georef::icp::{IcpConfig, IcpRefiner};
use georef::model::{Config, GeoRef};
use georef::msgs::builtin_interfaces::Time;
use georef::msgs::georef_msgs::{ObjectCloud, ObjectCloudArray, RefinementStatus};
use georef::msgs::pointcloud::encode_xyz;
use georef::msgs::sensor_msgs::CameraInfo;
use georef::msgs::std_msgs::Header;
use georef::msgs::vision_msgs::Detection3DArray;
use georef::msgs::visualization_msgs::MarkerArray;
use georef::priors::Priors;
use georef::refine::{GeoRefRefiner, RefineOptions};
use georef::replay::{replay, ReplayOptions, ReplaySummary};
use georef::status::StatusCode;
use georef::synth::{ModelLibrary, SceneConfig, SceneGenerator};
use std::path::Path;

const WEIGHTS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../shared/fixtures/georef_parity/weights.safetensors"
);
const FRAMES: u64 = 4;

fn refiner() -> GeoRefRefiner {
    let model = GeoRef::load(&Config::paper(), Path::new(WEIGHTS), &Device::Cpu).unwrap();
    GeoRefRefiner::new(
        model,
        Priors::load_dir(&Priors::shipped_dir()).unwrap(),
        Device::Cpu,
    )
}

fn header(i: u64) -> Header {
    Header {
        stamp: Time {
            sec: 1_000 + i as i32,
            nanosec: 500,
        },
        frame_id: "camera_color_optical_frame".into(),
    }
}

/// One frame's messages, to be edited by a test before writing.
struct FrameMsgs {
    clouds: ObjectCloudArray,
    detections: Detection3DArray,
    truth: Detection3DArray,
}

fn scene_frames() -> (georef::geometry::Camera, Vec<FrameMsgs>) {
    let library = ModelLibrary::load(&ModelLibrary::default_dir()).unwrap();
    let cfg = SceneConfig {
        objects_min: 2,
        objects_max: 3,
        max_points: 400,
        seed: 7,
        ..SceneConfig::default()
    };
    let generator = SceneGenerator::new(&library, cfg).unwrap();
    let mut out = Vec::new();
    let mut camera = None;
    for i in 0..FRAMES {
        let f = generator.frame(i);
        camera = Some(f.camera);
        let h = header(i);
        let mut m = FrameMsgs {
            clouds: ObjectCloudArray {
                header: h.clone(),
                clouds: vec![],
            },
            detections: Detection3DArray {
                header: h.clone(),
                detections: vec![],
            },
            truth: Detection3DArray {
                header: h.clone(),
                detections: vec![],
            },
        };
        for (k, o) in f.objects.iter().enumerate() {
            let id = format!("synth/{i:04}/{k}");
            m.clouds.clouds.push(ObjectCloud {
                id: id.clone(),
                cloud: encode_xyz(h.clone(), &o.points),
            });
            m.detections.detections.push(detection_message(
                &h,
                &id,
                o.category.name(),
                &o.initial,
                o.score,
            ));
            m.truth.detections.push(ground_truth_message(
                &h,
                &GroundTruthObject {
                    id: format!("{id}/gt"),
                    class: o.category.name().into(),
                    estimate: o.gt,
                    handle_visible: o.handle_visible,
                },
            ));
        }
        out.push(m);
    }
    (camera.unwrap(), out)
}

/// Writes camera_info (unless `camera_info_after` says after which frame; with
/// `unusable_first`, one with a zero focal length first), then each frame's clouds,
/// detections and ground truth at its stamp.
fn write_bag(
    path: &Path,
    camera: &georef::geometry::Camera,
    frames: &[FrameMsgs],
    camera_info_after: Option<usize>,
    unusable_first: bool,
) {
    let mut w = BagWriter::with_chunk_size(
        std::io::BufWriter::new(std::fs::File::create(path).unwrap()),
        16 * 1024,
    )
    .unwrap();
    let info = CameraInfo::from_camera(header(0), camera);
    let t = |i: u64, k: u64| {
        Time {
            sec: 1_000 + i as i32,
            nanosec: 500,
        }
        .as_nanos()
            + k
    };
    if camera_info_after.is_none() {
        w.write(TOPIC_CAMERA_INFO, t(0, 0), &info).unwrap();
    } else if unusable_first {
        let mut bad = info.clone();
        bad.k[0] = 0.0;
        w.write(TOPIC_CAMERA_INFO, t(0, 0), &bad).unwrap();
    }
    for (i, f) in frames.iter().enumerate() {
        let i64_ = i as u64;
        w.write(TOPIC_OBJECT_CLOUDS, t(i64_, 1), &f.clouds).unwrap();
        w.write(TOPIC_DETECTIONS, t(i64_, 2), &f.detections)
            .unwrap();
        w.write(TOPIC_GROUND_TRUTH, t(i64_, 3), &f.truth).unwrap();
        if camera_info_after == Some(i) {
            w.write(TOPIC_CAMERA_INFO, t(i64_, 4), &info).unwrap();
        }
    }
    w.finish().unwrap();
}

fn options() -> ReplayOptions {
    ReplayOptions {
        refine: RefineOptions {
            iterations: 2,
            seed: 3,
            first_step: 1,
        },
        max_pending: 8,
        tracking: None,
    }
}

fn run(input: &Path, output: &Path) -> ReplaySummary {
    let r = refiner();
    replay(input, output, &r, &options(), &mut |_, _| {}).unwrap()
}

/// The ICP baseline: a real refiner that is much faster than the network in debug
/// builds, for the checks that are about the replay plumbing rather than the refiner.
fn icp() -> IcpRefiner {
    IcpRefiner::new(
        &Priors::load_dir(&Priors::shipped_dir()).unwrap(),
        IcpConfig::default(),
    )
}

fn run_icp(input: &Path, output: &Path) -> ReplaySummary {
    replay(input, output, &icp(), &options(), &mut |_, _| {}).unwrap()
}

fn to_json(m: &BagMessage) -> serde_json::Value {
    use serde_json::to_value;
    match m.schema_name() {
        "sensor_msgs/msg/CameraInfo" => to_value(m.decode::<CameraInfo>().unwrap()),
        "georef_msgs/msg/ObjectCloudArray" => to_value(m.decode::<ObjectCloudArray>().unwrap()),
        "vision_msgs/msg/Detection3DArray" => to_value(m.decode::<Detection3DArray>().unwrap()),
        "georef_msgs/msg/RefinementStatus" => to_value(m.decode::<RefinementStatus>().unwrap()),
        "visualization_msgs/msg/MarkerArray" => to_value(m.decode::<MarkerArray>().unwrap()),
        other => panic!("unexpected schema {other}"),
    }
    .unwrap()
}

#[test]
fn replay_refines_every_detection_and_output_decodes_in_python() {
    let dir = tempfile::tempdir().unwrap();
    let (camera, frames) = scene_frames();
    let input = dir.path().join("in.mcap");
    let output = dir.path().join("out.mcap");
    write_bag(&input, &camera, &frames, None, false);
    let detections: usize = frames.iter().map(|f| f.detections.detections.len()).sum();
    let summary = run(&input, &output);
    assert_eq!(
        summary.count(StatusCode::Ok),
        detections as u64,
        "{}",
        summary.report()
    );
    assert_eq!(
        summary.status_counts.values().sum::<u64>(),
        detections as u64
    );
    assert_eq!(summary.frames_refined, FRAMES);
    assert!(summary.damage.is_empty());
    let rows = summary
        .metrics
        .as_ref()
        .expect("ground truth present → metrics");
    assert_eq!(
        rows.iter().map(|r| r.0.as_str()).collect::<Vec<_>>(),
        ["initial", "iteration 1", "iteration 2"]
    );
    let report = summary.report();
    assert!(
        report.contains("iteration 2") && report.contains("mean"),
        "{report}"
    );

    let msgs: Vec<BagMessage> = BagReader::open(&output)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let count = |topic: &str| msgs.iter().filter(|m| m.topic() == topic).count();
    assert_eq!(count(TOPIC_CAMERA_INFO), 1);
    assert_eq!(count(TOPIC_OBJECT_CLOUDS), FRAMES as usize);
    assert_eq!(count(TOPIC_GROUND_TRUTH), FRAMES as usize);
    assert_eq!(count(TOPIC_REFINED), FRAMES as usize);
    assert_eq!(count(TOPIC_MARKERS), FRAMES as usize);
    assert_eq!(count(TOPIC_STATUS), detections);
    // Refined arrays carry the input's header and ids, with poses that moved.
    for (f, m) in frames
        .iter()
        .zip(msgs.iter().filter(|m| m.topic() == TOPIC_REFINED))
    {
        let refined: Detection3DArray = m.decode().unwrap();
        assert_eq!(refined.header, f.detections.header);
        let ids: Vec<&str> = refined.detections.iter().map(|d| d.id.as_str()).collect();
        let want: Vec<&str> = f
            .detections
            .detections
            .iter()
            .map(|d| d.id.as_str())
            .collect();
        assert_eq!(ids, want);
        for (r, d) in refined.detections.iter().zip(&f.detections.detections) {
            let (r, d) = (parse_detection(r).unwrap(), parse_detection(d).unwrap());
            assert_eq!(r.class, d.class);
            assert!((r.estimate.translation - d.estimate.translation).norm() > 0.0);
            assert!(
                (r.estimate.translation - d.estimate.translation).norm() < 0.5,
                "refined pose stays near the object"
            );
        }
    }
    for m in msgs.iter().filter(|m| m.topic() == TOPIC_STATUS) {
        let s: RefinementStatus = m.decode().unwrap();
        assert_eq!(
            (s.code, s.iterations, s.rotation_change_deg.len()),
            (0, 2, 2),
            "{s:?}"
        );
    }
    // ICP through the same path, twice: identical outputs (statuses differ only in
    // their elapsed time).
    let icp_out = dir.path().join("icp.mcap");
    let again = dir.path().join("again.mcap");
    let s = run_icp(&input, &icp_out);
    run_icp(&input, &again);
    let a: Vec<BagMessage> = BagReader::open(&icp_out)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let b: Vec<BagMessage> = BagReader::open(&again)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        if x.topic() != TOPIC_STATUS {
            assert_eq!(x.data(), y.data(), "{}", x.topic());
        }
    }
    // ICP moves the noisy initial poses enough that the metrics rows differ, so the
    // rows do score each iteration's poses.
    assert_eq!(s.count(StatusCode::Ok), detections as u64, "{}", s.report());
    let rows = s.metrics.as_ref().unwrap();
    assert_ne!(
        rows[0].1.mean,
        rows[2].1.mean,
        "ICP changed nothing?\n{}",
        s.report()
    );
    // Replaying an output bag replaces its outputs instead of duplicating them.
    let twice = dir.path().join("twice.mcap");
    let t = run_icp(&output, &twice);
    assert_eq!(t.replaced, (2 * FRAMES as usize + detections) as u64);
    assert_eq!(BagReader::open(&twice).unwrap().count(), msgs.len());
    // Independent decode of every output message.
    let expected: Vec<serde_json::Value> = msgs
        .iter()
        .map(|m| serde_json::json!({"topic": m.topic(), "log_time": m.log_time(), "schema": m.schema_name(), "value": to_json(m)}))
        .collect();
    let json_path = dir.path().join("expected.json");
    std::fs::write(&json_path, serde_json::to_string(&expected).unwrap()).unwrap();
    let out = bag_support::run_python("bag_check.py", &[&output, &json_path]);
    assert!(out.contains(&format!("{} messages", msgs.len())), "{out}");
}

/// Frames that come before the first camera_info wait for it (camera_info travels on
/// its own topic, so a recorder can log the first one after the first frame).
#[test]
fn frames_before_the_first_camera_info_are_refined_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let (camera, frames) = scene_frames();
    let input = dir.path().join("late.mcap");
    write_bag(&input, &camera, &frames[..2], Some(0), false);
    let s = run_icp(&input, &dir.path().join("out.mcap"));
    let total: u64 = frames[..2].iter().map(|f| f.detections.detections.len() as u64).sum();
    assert_eq!(s.count(StatusCode::Ok), total, "{}", s.report());
    // Without any camera_info, every detection says so at the end of the input.
    let none = dir.path().join("none.mcap");
    write_bag(&none, &camera, &frames[..2], Some(99), false);
    let s = run_icp(&none, &dir.path().join("out2.mcap"));
    assert_eq!(s.count(StatusCode::NoCameraInfo), total, "{}", s.report());
}

/// Every malformed input of the issue in one bag: each becomes statuses with reasons
/// and counts, the good detections still refine, and a cut-off bag keeps what precedes
/// the cut.
#[test]
fn malformed_inputs_become_statuses_not_crashes() {
    let dir = tempfile::tempdir().unwrap();
    let (camera, mut frames) = scene_frames();
    // Frame 0 comes before any usable camera_info.
    // Frame 1: a detection without cloud and a cloud without detection.
    let lonely = frames[1].detections.detections.len();
    let extra = frames[1].detections.detections[0].clone();
    frames[1]
        .detections
        .detections
        .push(georef::msgs::vision_msgs::Detection3D {
            id: "lonely".into(),
            ..extra
        });
    let mut orphan = frames[1].clouds.clouds[0].clone();
    orphan.id = "orphan".into();
    frames[1].clouds.clouds.push(orphan);
    // Frame 2: an unknown class and a corrupt PointCloud2.
    frames[2].detections.detections[0].results[0]
        .hypothesis
        .class_id = "teapot".into();
    frames[2].clouds.clouds[1].cloud.data.truncate(100);
    frames[2].clouds.clouds[1].cloud.row_step = 12 * frames[2].clouds.clouds[1].cloud.width;
    let input = dir.path().join("bad.mcap");
    write_bag(&input, &camera, &frames, Some(0), true);
    let output = dir.path().join("out.mcap");
    let s = run(&input, &output);
    let n0 = frames[0].detections.detections.len() as u64;
    assert_eq!(s.count(StatusCode::NoCameraInfo), n0, "{}", s.report());
    assert_eq!(s.count(StatusCode::NoCloud), 1);
    assert_eq!(s.count(StatusCode::NoDetection), 1);
    assert_eq!(s.count(StatusCode::UnknownClass), 1);
    assert_eq!(s.count(StatusCode::MalformedCloud), 1);
    let total: u64 = frames
        .iter()
        .map(|f| f.detections.detections.len() as u64)
        .sum();
    assert_eq!(
        s.count(StatusCode::Ok),
        total - n0 - 1 - 2,
        "{}",
        s.report()
    );
    let statuses: Vec<RefinementStatus> = BagReader::open(&output)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.topic() == TOPIC_STATUS)
        .map(|m| m.decode().unwrap())
        .collect();
    let find = |id: &str| statuses.iter().find(|s| s.id == id).unwrap();
    assert!(
        find("lonely").reason.contains("no cloud"),
        "{:?}",
        find("lonely")
    );
    assert!(find("orphan").reason.contains("no detection"));
    assert!(
        find(&frames[2].detections.detections[0].id)
            .reason
            .contains("teapot"),
        "{:?}",
        find(&frames[2].detections.detections[0].id)
    );
    assert!(find(&frames[2].detections.detections[1].id)
        .reason
        .contains("bytes"));
    assert!(find(&frames[0].detections.detections[0].id)
        .reason
        .contains("camera_info"));
    assert_eq!(lonely + 1, frames[1].detections.detections.len());

    // The same bag cut short: the frames before the cut are still refined, the frame
    // cut in half reports its orphans, the summary says the input is damaged.
    let bytes = std::fs::read(&input).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let cut_out = dir.path().join("cut_out.mcap");
    let c = run_icp(&cut, &cut_out);
    assert!(!c.damage.is_empty(), "{}", c.report());
    assert!(
        c.count(StatusCode::Ok) > 0 && c.count(StatusCode::Ok) < s.count(StatusCode::Ok),
        "{}",
        c.report()
    );
    assert!(c.report().contains("damaged"));
    assert!(c.messages < s.messages);
    // The output of a damaged input is itself a complete bag.
    assert!(BagReader::open(&cut_out).unwrap().all(|m| m.is_ok()));

    // The CLI prints the counts per status and the warning, and exits 3 (damaged input,
    // output written from the rest).
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_georef"))
        .args([
            "replay",
            cut.to_str().unwrap(),
            "--out",
            dir.path().join("cli.mcap").to_str().unwrap(),
            "--iterations",
            "1",
            "--model",
            WEIGHTS,
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert_eq!(
        out.status.code(),
        Some(3),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for word in [
        "ok ",
        "no_camera_info",
        "WARNING: the input bag is damaged",
        "iteration 1",
    ] {
        assert!(stdout.contains(word), "{word} missing from:\n{stdout}");
    }
}
