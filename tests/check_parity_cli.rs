//! `georef check-parity` as a user runs it: on the shared fixture with both weight
//! files, and on a doctored copy whose recorded translation is off, which must fail.

use candle_core::{Device, Tensor};
use std::path::Path;
use std::process::{Command, Output};

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity");

fn georef(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef")).args(args).output().unwrap()
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn the_shared_fixture_passes_with_both_weight_files() {
    let weights = Path::new(FIXTURE).join("weights.pth");
    for args in [vec!["check-parity", FIXTURE], vec!["check-parity", FIXTURE, "--weights", weights.to_str().unwrap()]] {
        let out = georef(&args);
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{args:?}\n{stdout}\n{stderr}");
        assert!(stdout.contains("parity ok"), "{stdout}");
        for q in ["feat_r", "feat_ts", "kps_feat_r", "kps_feat_ts", "rot6d", "dt", "ds"] {
            assert!(stdout.lines().any(|l| l.starts_with(q) && l.ends_with("ok")), "{q} missing:\n{stdout}");
        }
        for step in 1..=4 {
            for q in ["rotation", "translation", "size"] {
                let row = stdout
                    .lines()
                    .find(|l| l.split_whitespace().take(2).eq([q, &step.to_string()]))
                    .unwrap_or_else(|| panic!("no row {q} {step}:\n{stdout}"));
                assert!(row.ends_with("ok"), "{row}");
            }
        }
        if args.len() > 2 {
            assert!(stdout.contains("weights.pth"), "{stdout}");
        }
    }
}

#[test]
fn a_shifted_recorded_translation_fails() {
    let dir = tempfile::tempdir().unwrap();
    let mut cases = candle_core::safetensors::load(Path::new(FIXTURE).join("cases.safetensors"), &Device::Cpu).unwrap();
    let t = &cases["iter3.translation"];
    // Move case 2's recorded x by 1 mm, far beyond the 1e-5 m tolerance.
    let mut shift = vec![0f32; t.elem_count()];
    shift[2 * 3] = 1e-3;
    let shifted = (t + Tensor::from_vec(shift, t.dims(), &Device::Cpu).unwrap()).unwrap();
    cases.insert("iter3.translation".into(), shifted);
    candle_core::safetensors::save(&cases, dir.path().join("cases.safetensors")).unwrap();

    let weights = Path::new(FIXTURE).join("weights.safetensors");
    let out = georef(&["check-parity", dir.path().to_str().unwrap(), "--weights", weights.to_str().unwrap()]);
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success(), "{stdout}");
    let row = stdout.lines().find(|l| l.starts_with("translation") && l.split_whitespace().nth(1) == Some("3")).unwrap();
    assert!(row.ends_with("FAIL"), "{row}");
    let dev: f64 = row.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!((dev - 1e-3).abs() < 1e-4, "{row}");
    // Only that row fails, and the error names it.
    assert_eq!(stdout.lines().filter(|l| l.ends_with("FAIL")).count(), 1, "{stdout}");
    assert!(stderr.contains("translation at iteration 3"), "{stderr}");

    // With a tolerance above the shift it passes again.
    let out = georef(&[
        "check-parity",
        dir.path().to_str().unwrap(),
        "--weights",
        weights.to_str().unwrap(),
        "--tolerance-translation",
        "2e-3",
    ]);
    assert!(out.status.success(), "{}", text(&out).0);
}

#[test]
fn a_directory_without_a_fixture_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = georef(&["check-parity", dir.path().to_str().unwrap()]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("neither weights.safetensors nor weights.pth"), "{stderr}");
    let weights = Path::new(FIXTURE).join("weights.safetensors");
    let out = georef(&["check-parity", dir.path().to_str().unwrap(), "--weights", weights.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).1.contains("cases.safetensors"), "{}", text(&out).1);
}
