//! `georef calibrate` end to end: step gains fitted on a rendered bag of train instances,
//! written beside a copy of the shipped weights, and then used by `georef replay` (or
//! not, with `--paper-steps`), as an operator who fine-tuned a model would do it.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn georef(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef")).args(args).current_dir(dir).output().unwrap()
}

fn ok(out: Output) -> String {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn shipped(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/models").join(name)
}

/// The per-category metrics of a replayed bag after its last iteration.
fn metrics(out_bag: &Path, dir: &Path) -> Value {
    serde_json::from_str(&ok(georef(&["eval", out_bag.to_str().unwrap(), "--format", "json"], dir))).unwrap()
}

#[test]
fn gains_are_fitted_written_beside_the_weights_and_used_by_replay_unless_paper_steps() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    ok(georef(&["synth", "--split", "train", "--frames", "60", "--seed", "4242", "--max-points", "400", "--out", "val.mcap"], dir));
    for f in ["georef.safetensors", "georef.json"] {
        std::fs::copy(shipped(f), dir.join(format!("m.{}", f.split_once('.').unwrap().1))).unwrap();
    }

    let table = ok(georef(&["calibrate", "--bag", "val.mcap", "--model", "m.safetensors", "--steps", "3"], dir));
    let written = dir.join("m.steps.json");
    let gains: Value = serde_json::from_str(&std::fs::read_to_string(&written).unwrap()).unwrap();
    assert!(gains["fitted_on"].as_str().unwrap().contains("val.mcap"), "{gains}");
    let per_category = gains["gains"].as_object().unwrap();
    assert!(per_category.len() >= 4, "most categories have the 30 detections a fit needs: {table}");
    for (category, steps) in per_category {
        let steps = steps.as_array().unwrap();
        assert_eq!(steps.len(), 3, "{category}");
        for g in steps {
            for k in ["translation", "rotation", "size"] {
                let v = g[k].as_f64().unwrap();
                assert!((0.0..=1.0).contains(&v), "{category} {k} = {v}");
            }
        }
    }
    // The shipped model's laptop translation reads little more than the centroid, so its
    // later steps are damped (docs/training.md, "Session 16").
    if let Some(laptop) = per_category.get("laptop") {
        assert!(laptop[2]["translation"].as_f64().unwrap() < 0.9, "{laptop}");
    }
    // Every printed row of three errors: the fitted gain or share is never worse than none
    // or the whole one.
    let categories = ["bottle", "bowl", "camera", "can", "laptop", "mug"];
    let rows: Vec<&str> = table.lines().filter(|l| l.split_whitespace().next().is_some_and(|w| categories.contains(&w))).collect();
    assert!(!rows.is_empty(), "{table}");
    for row in &rows {
        for cell in row.split_whitespace().filter(|c| c.matches('→').count() == 2) {
            let v: Vec<f64> = cell.split('→').map(|x| x.parse().unwrap()).collect();
            assert!(v[1] <= v[0] + 1e-9 && v[1] <= v[2] + 1e-9, "{row}");
        }
    }
    // The grown box's rows (class, n, quantile, gate, translation, box error, IoU75): only
    // the categories with a definite orientation are tried; a setting is written as
    // printed, lowers the translation error and does not raise the box error.
    let extent_rows: Vec<Vec<&str>> = rows
        .iter()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|w| w.len() == 7 && w[4..].iter().all(|c| c.matches('→').count() == 1))
        .collect();
    assert!(!extent_rows.is_empty(), "{table}");
    for w in &extent_rows {
        assert!(["camera", "laptop", "mug"].contains(&w[0]), "{w:?}");
        let pair = |c: &str| -> (f64, f64) {
            let v: Vec<f64> = c.split('→').map(|x| x.parse().unwrap()).collect();
            (v[0], v[1])
        };
        let written = gains.get("extent").and_then(|e| e.get(w[0]));
        if w[2] == "-" {
            assert!(written.is_none(), "{w:?} against {gains}");
            continue;
        }
        let (t, b) = (pair(w[4]), pair(w[5]));
        assert!(t.1 < t.0 && b.1 <= b.0 + 1e-9, "{w:?}");
        let written = written.unwrap_or_else(|| panic!("{w:?} not written: {gains}"));
        assert!((written["quantile"].as_f64().unwrap() - w[2].parse::<f64>().unwrap()).abs() < 0.005, "{w:?}");
        assert!((written["gate"].as_f64().unwrap() - w[3].parse::<f64>().unwrap()).abs() < 0.005, "{w:?}");
    }

    // The alignment's rows: every detection of a train instance had its own instance
    // left out of the shapes it was fitted to (else the shapes would fit it perfectly).
    let align_rows: Vec<Vec<&str>> = table
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|w| w.len() == 11 && categories.contains(&w[0]) && ["prior", "shapes"].contains(&w[3]))
        .collect();
    assert!(align_rows.len() >= 4, "{table}");
    for w in &align_rows {
        assert_eq!(w[7], w[1], "left out = detections: {w:?}");
        // Only a mug fitted to its prior tries the twist search; where it is used, it
        // beat the plain fit and its margin is written as printed.
        let written = gains.get("align_twist").and_then(|t| t.get(w[0])).and_then(Value::as_f64);
        match w[8].split_once('@') {
            Some((error, margin)) => {
                let prior: f64 = w[6].split('/').next().unwrap().parse().unwrap();
                assert!(error.parse::<f64>().unwrap() < prior, "{w:?}");
                assert!((written.unwrap() - margin.parse::<f64>().unwrap()).abs() < 1e-9, "{w:?} against {gains}");
            }
            None => {
                assert!(written.is_none(), "{w:?} against {gains}");
                assert_eq!(w[8] != "-", w[0] == "mug" && w[3] == "prior", "{w:?}");
            }
        }
        // A centre share only where the turn is applied, and written as printed.
        let (share, centre): (f64, f64) = (w[2].parse().unwrap(), w[9].parse().unwrap());
        assert!((0.0..=1.0).contains(&centre) && (share > 0.0 || centre == 0.0), "{w:?}");
        let written = gains["align_centre"].get(w[0]).and_then(Value::as_f64).unwrap_or(0.0);
        assert!((written - centre).abs() < 0.005, "{w:?} against {gains}");
    }

    // Replay loads the gains beside the weights; --paper-steps is a copy without them.
    ok(georef(&["replay", "val.mcap", "--model", "m.safetensors", "--out", "gains.mcap"], dir));
    ok(georef(&["replay", "val.mcap", "--model", "m.safetensors", "--paper-steps", "--out", "paper.mcap"], dir));
    std::fs::copy(dir.join("m.safetensors"), dir.join("bare.safetensors")).unwrap();
    std::fs::copy(dir.join("m.json"), dir.join("bare.json")).unwrap();
    ok(georef(&["replay", "val.mcap", "--model", "bare.safetensors", "--out", "bare.mcap"], dir));
    let (with, paper, bare) = (metrics(&dir.join("gains.mcap"), dir), metrics(&dir.join("paper.mcap"), dir), metrics(&dir.join("bare.mcap"), dir));
    assert_eq!(paper, bare, "--paper-steps is the model without a gains file");
    assert_ne!(with, paper, "the fitted gains change the refinement");

    // A damaged bag is refused, not fitted on its first half.
    let bytes = std::fs::read(dir.join("val.mcap")).unwrap();
    std::fs::write(dir.join("cut.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    let cut = georef(&["calibrate", "--bag", "cut.mcap", "--model", "m.safetensors", "--out", "cut.steps.json"], dir);
    let err = String::from_utf8_lossy(&cut.stderr);
    assert!(!cut.status.success() && err.contains("damaged") && !dir.join("cut.steps.json").exists(), "{err}");

    // The output may not replace an input, and a broken gains file is named.
    let refused = georef(&["calibrate", "--bag", "val.mcap", "--model", "m.safetensors", "--out", "val.mcap"], dir);
    assert!(!refused.status.success());
    std::fs::write(&written, r#"{"gains": {"laptop": [{"translation": 3, "rotation": 1, "size": 1}]}}"#).unwrap();
    let bad = georef(&["replay", "val.mcap", "--model", "m.safetensors", "--out", "x.mcap"], dir);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("m.steps.json") && err.contains("translation gain 3"), "{err}");
}
