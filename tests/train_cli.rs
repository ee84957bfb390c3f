//! `georef train` end to end, as an operator drives it: a short run that keeps its
//! checkpoints, a resumed and lengthened continuation, and a kept checkpoint refining a
//! validation bag of train instances (how the shipped model is chosen).

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn georef(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_georef")).args(args).current_dir(dir).output().unwrap()
}

fn ok(out: Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    err
}

fn iteration(dir: &Path) -> u64 {
    let state: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap()).unwrap();
    state["iteration"].as_u64().unwrap()
}

/// Iterations of the log's records of `kind`.
fn logged(run: &Path, kind: &str) -> Vec<u64> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|r| r["kind"] == kind)
        .map(|r| r["iteration"].as_u64().unwrap())
        .collect()
}

#[test]
fn a_run_keeps_its_checkpoints_resumes_longer_and_a_kept_checkpoint_refines_a_bag() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let run = dir.join("run");
    let run_s = run.to_str().unwrap();
    let drive = [
        "--pool-frames", "2", "--held-out-frames", "1", "--checkpoint-every", "2", "--log-every", "1", "--keep-checkpoints",
        "--laptop-lid-deg=-10,12",
    ];
    let mut first = vec![
        "train", "--out", run_s, "--batch", "2", "--iterations", "4", "--steps", "2", "--step-warmup", "0", "--warmup", "1",
        "--step-sampling", "tail",
    ];
    first.extend(drive);
    ok(georef(&first, dir));
    for it in [2, 4] {
        let kept = run.join("checkpoints").join(it.to_string());
        assert_eq!(iteration(&kept), it);
        assert!(kept.join("model.safetensors").is_file() && kept.join("model.json").is_file());
        assert!(!kept.join("optimizer.safetensors").exists(), "kept checkpoints hold weights only");
    }
    assert_eq!(iteration(&run.join("last")), 4);
    assert_eq!(logged(&run, "eval"), [2, 4]);

    // A lid turn past the hinge's range is refused before anything trains.
    let bad_run = dir.join("bad");
    let mut bad = first.clone();
    bad[2] = bad_run.to_str().unwrap();
    *bad.iter_mut().find(|a| a.starts_with("--laptop-lid-deg")).unwrap() = "--laptop-lid-deg=50";
    let refused = georef(&bad, dir);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("laptop lid turn 50"), "{}", String::from_utf8_lossy(&refused.stderr));

    // The run records the release's translation weight unless told otherwise, and a
    // weight that is not positive is refused before anything trains.
    let state: Value = serde_json::from_str(&std::fs::read_to_string(run.join("last").join("state.json")).unwrap()).unwrap();
    assert_eq!(state["train"]["trans_loss_weight"], 1.0);
    let mut bad = first.clone();
    bad[2] = bad_run.to_str().unwrap();
    bad.extend(["--trans-loss-weight", "0"]);
    let refused = georef(&bad, dir);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--trans-loss-weight 0"), "{}", String::from_utf8_lossy(&refused.stderr));

    // A second start on the same directory is refused rather than overwriting the run.
    let again = georef(&first, dir);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a run"));

    // A resumption that would draw other rendered frames (here: without the lid turns)
    // is refused, and the error gives the flags the run was started with.
    let forgot: Vec<&str> = ["train", "--out", run_s, "--resume", "--extend-to", "6"]
        .into_iter()
        .chain(drive.into_iter().filter(|a| !a.starts_with("--laptop-lid-deg")))
        .collect();
    let refused = georef(&forgot, dir);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("--laptop-lid-deg=-10,12"), "{err}");
    assert_eq!(iteration(&run.join("last")), 4, "nothing trained");

    let mut resume = vec!["train", "--out", run_s, "--resume", "--extend-to", "6"];
    resume.extend(drive);
    ok(georef(&resume, dir));
    assert_eq!(iteration(&run.join("last")), 6);
    assert_eq!(iteration(&run.join("checkpoints/6")), 6);
    assert_eq!(logged(&run, "train"), [1, 2, 3, 4, 5, 6], "each iteration logged once across the resume");
    let state: Value = serde_json::from_str(&std::fs::read_to_string(run.join("last/state.json")).unwrap()).unwrap();
    assert_eq!(state["train"]["iterations"], 6);
    assert_eq!(state["train"]["step_sampling"], "tail");

    // The selection workflow: a validation bag of train instances, refined by a kept checkpoint.
    let val = dir.join("val.mcap");
    ok(georef(&["synth", "--split", "train", "--frames", "2", "--seed", "7", "--out", val.to_str().unwrap()], dir));
    let refined = dir.join("refined.mcap");
    let kept = run.join("checkpoints/4/model.safetensors");
    let out = georef(
        &["replay", val.to_str().unwrap(), "--out", refined.to_str().unwrap(), "--model", kept.to_str().unwrap()],
        dir,
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("iteration 4"), "{table}");
}
