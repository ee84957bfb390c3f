//! `georef plot losses` turns a training log into a PNG; a log without training
//! records is refused with a reason.

use georef::train::log::{append, LogRecord};
use georef::train::loss::LossValues;
use georef::train::trainer::EvalReport;
use std::process::Command;

fn loss(total: f64) -> LossValues {
    LossValues { point: total / 5.0, rot: total / 5.0, trans_xy: total / 5.0, trans_z: total / 5.0, size: total / 5.0, total }
}

#[test]
fn a_training_log_becomes_a_loss_curve_png() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log.jsonl");
    for it in (5..=50).step_by(5) {
        let l = 0.5 / it as f64;
        append(&log, &LogRecord::Train { iteration: it, lr: 1e-4, steps: 2, loss: vec![loss(l), loss(0.8 * l)], wall_s: it as f64, rss_mib: Some(900.0) }).unwrap();
        if it % 25 == 0 {
            let report = EvalReport {
                loss: vec![loss(l), loss(0.9 * l)],
                within_5deg_2cm: vec![0.1, 0.2, 0.3],
                rot_deg: vec![15.0, 10.0, 8.0],
                trans_cm: vec![2.0, 1.5, 1.2],
                size_rel: vec![0.1, 0.08, 0.07],
            };
            append(&log, &LogRecord::Eval { iteration: it, report, best: true }).unwrap();
        }
    }
    // A line cut by a crash mid-write is skipped.
    std::fs::write(&log, std::fs::read_to_string(&log).unwrap() + "{\"kind\":\"train\",\"itera").unwrap();
    let png = dir.path().join("losses.png");
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["plot", "losses", "--log"])
        .arg(&log)
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (900, 700));
    // Not a blank canvas: the curves and labels put many non-white pixels on it.
    let inked = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
    assert!(inked > 5_000, "{inked}");

    let empty = dir.path().join("empty.jsonl");
    std::fs::write(&empty, "").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_georef"))
        .args(["plot", "losses", "--log"])
        .arg(&empty)
        .arg("--out")
        .arg(dir.path().join("x.png"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no training records"));
}
