//! Tracking end to end in `georef replay`: a `georef synth --sequence` bag (detections
//! every 4th frame) with one object's cloud cut from one frame, replayed with the
//! shipped model: tracked frames are refined from the tracks, the cut track is lost
//! (`TRACK_LOST`) and re-seeded by the next detection, and `georef eval` reports the
//! frames-since-detection buckets.

use candle_core::Device;
use georef::bag::{BagReader, BagWriter};
use georef::eval::sequence::{sequence_from_bag, Variant};
use georef::frame::{TOPIC_DETECTIONS, TOPIC_OBJECT_CLOUDS, TOPIC_REFINED, TOPIC_STATUS};
use georef::model::{Config, GeoRef};
use georef::msgs::georef_msgs::{ObjectCloudArray, RefinementStatus, SOURCE_DETECTION, SOURCE_TRACK};
use georef::msgs::vision_msgs::Detection3DArray;
use georef::priors::Priors;
use georef::refine::{GeoRefRefiner, RefineOptions};
use georef::replay::{replay, ReplayOptions};
use georef::status::StatusCode;
use georef::track::TrackerConfig;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const FRAMES: u64 = 12;
const DETECT_EVERY: u64 = 4;
/// The frame whose first cloud is cut.
const CUT: u64 = 5;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn synth_sequence(out: &Path) {
    let o = Command::new(env!("CARGO_BIN_EXE_georef"))
        .current_dir(root())
        .args(["synth", "--split", "test", "--sequence", "hand-held", "--seed", "3"])
        .args(["--frames", &FRAMES.to_string(), "--detect-every", &DETECT_EVERY.to_string()])
        .args(["--objects-min", "2", "--objects-max", "3", "--max-points", "300", "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "synth failed: {}", String::from_utf8_lossy(&o.stderr));
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("sequence 0:") && log.contains("m/s mean"), "{log}");
}

/// Copies `input` with the first cloud of frame `CUT` removed; returns its id.
fn cut_one_cloud(input: &Path, output: &Path) -> String {
    let mut w = BagWriter::create(output).unwrap();
    let mut frame = 0u64;
    let mut cut = None;
    for m in BagReader::open(input).unwrap() {
        let m = m.unwrap();
        if m.topic() == TOPIC_OBJECT_CLOUDS {
            if frame == CUT {
                let mut c: ObjectCloudArray = m.decode().unwrap();
                cut = Some(c.clouds.remove(0).id);
                w.write(TOPIC_OBJECT_CLOUDS, m.log_time(), &c).unwrap();
                frame += 1;
                continue;
            }
            frame += 1;
        }
        w.copy(&m).unwrap();
    }
    w.finish().unwrap();
    cut.expect("the sequence has a frame CUT")
}

fn refiner() -> GeoRefRefiner {
    let weights = root().join("config/models/georef.safetensors");
    let cfg = Config::load_beside(&weights).unwrap();
    let model = GeoRef::load(&cfg, &weights, &Device::Cpu).unwrap();
    GeoRefRefiner::new(model, Priors::load_dir(&Priors::shipped_dir()).unwrap(), Device::Cpu)
}

/// Statuses by (frame index, id), frames counted in stamp order.
fn statuses(path: &Path) -> BTreeMap<(u64, String), RefinementStatus> {
    let mut stamps = Vec::new();
    let mut all = Vec::new();
    for m in BagReader::open(path).unwrap() {
        let m = m.unwrap();
        match m.topic() {
            TOPIC_DETECTIONS => stamps.push(m.decode::<Detection3DArray>().unwrap().header.stamp),
            TOPIC_STATUS => all.push(m.decode::<RefinementStatus>().unwrap()),
            _ => {}
        }
    }
    stamps.sort();
    all.into_iter()
        .map(|s| {
            let i = stamps.iter().position(|t| *t == s.header.stamp).expect("a status of a known frame") as u64;
            ((i, s.id.clone()), s)
        })
        .collect()
}

#[test]
fn tracks_between_detections_lose_a_cut_cloud_and_reseed_it() {
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("seq.mcap");
    let input = dir.path().join("cut.mcap");
    let output = dir.path().join("out.mcap");
    synth_sequence(&synth);
    let cut = cut_one_cloud(&synth, &input);
    let options = ReplayOptions {
        refine: RefineOptions { iterations: 2, seed: 0, first_step: 1 },
        max_pending: 8,
        tracking: Some(TrackerConfig { max_age: Duration::from_millis(500), min_fit: 0.0, iterations: 1 }),
    };
    let summary = replay(&input, &output, &refiner(), &options, &mut |_, _| {}).unwrap();
    assert!(summary.count(StatusCode::TrackLost) >= 1, "{}", summary.report());
    let s = statuses(&output);
    let code = |i: u64, id: &str| s.get(&(i, id.to_string())).map(|x| (x.code, x.init_source, x.frames_since_detection));
    let ok = StatusCode::Ok as u8;
    // Every frame: each cloud is refined, from its detection or from its track.
    for i in 0..FRAMES {
        let since = (i % DETECT_EVERY) as u32;
        let source = if since == 0 { SOURCE_DETECTION } else { SOURCE_TRACK };
        let mut refined = 0;
        for ((j, id), st) in &s {
            if *j != i || id == &cut {
                continue;
            }
            // An object occluded or out of view for a frame ends its track like the cut one.
            if st.code == ok {
                assert_eq!((st.init_source, st.frames_since_detection), (source, since), "frame {i} {id}: {st:?}");
                // A detection gets `iterations` steps, a tracked cloud the tracker's one.
                assert_eq!(st.iterations, if since == 0 { 2 } else { 1 }, "frame {i} {id}");
                refined += 1;
            }
        }
        assert!(refined >= 1, "frame {i}: nothing refined: {s:#?}");
    }
    // The cut id: tracked up to the cut, lost at it, an orphan cloud until the next
    // detection, then tracked again from the re-seeded pose.
    assert_eq!(code(4, &cut), Some((ok, SOURCE_DETECTION, 0)));
    let lost = &s[&(CUT, cut.clone())];
    assert_eq!((lost.code, lost.init_source, lost.frames_since_detection), (StatusCode::TrackLost as u8, SOURCE_TRACK, 1));
    assert!(lost.reason.contains("no longer in the frame"), "{}", lost.reason);
    for i in CUT + 1..8 {
        assert_eq!(code(i, &cut).map(|c| c.0), Some(StatusCode::NoDetection as u8), "frame {i}");
    }
    assert_eq!(code(8, &cut), Some((ok, SOURCE_DETECTION, 0)));
    assert_eq!(code(9, &cut), Some((ok, SOURCE_TRACK, 1)));

    // The published refined arrays carry the tracked ids too.
    let mut refined_ids = 0;
    for m in BagReader::open(&output).unwrap() {
        let m = m.unwrap();
        if m.topic() == TOPIC_REFINED {
            refined_ids += m.decode::<Detection3DArray>().unwrap().detections.len();
        }
    }
    let ok_statuses = s.values().filter(|x| x.code == ok).count();
    assert_eq!(refined_ids, ok_statuses);

    // Metrics over time: every bucket the sequence reaches has frames, and the
    // published scoring predicts on tracked frames where detection-only refinement holds.
    let seq = sequence_from_bag(&output).unwrap();
    assert_eq!(seq.frames.len() as u64, FRAMES);
    assert_eq!(seq.max_since(), (DETECT_EVERY - 1) as u32);
    assert!(seq.tracked_statuses > 0);
    let (_, n0) = seq.metrics(Variant::Published, 0, 0).unwrap();
    let (_, n1) = seq.metrics(Variant::Published, 1, 5).unwrap();
    assert_eq!((n0, n1), (3, 9));
    assert!(seq.metrics(Variant::Held, 6, 15).is_none());
    let table = seq.bucket_table(&Variant::ALL);
    assert!(table.contains("last detection held 1-5") && table.contains("as published 0"), "{table}");
    let o = Command::new(env!("CARGO_BIN_EXE_georef")).args(["eval"]).arg(&output).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && text.contains("by frames since detection"), "{text}");
    // The JSON carries the same buckets, per category too.
    let o = Command::new(env!("CARGO_BIN_EXE_georef")).args(["eval", "--format", "json"]).arg(&output).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (m1, _) = seq.metrics(Variant::Published, 1, 5).unwrap();
    let bucket = &json["by_frames_since_detection"]["as published"]["1-5"];
    assert_eq!(bucket["frames"], 9, "{json}");
    for (class, set) in &m1.per_class {
        let got = bucket["per_class"][class.name()]["2cm"].as_f64().unwrap();
        assert!((got - set.cm2).abs() < 1e-9, "{class}: {got} vs {}", set.cm2);
    }
    let mean = bucket["mean"]["5deg2cm"].as_f64().unwrap();
    assert!((mean - georef::eval::sequence::present_mean(&m1).deg5_cm2).abs() < 1e-9);
    assert!(json["by_frames_since_detection"]["last detection held"]["0"]["per_class"].is_object());
}
