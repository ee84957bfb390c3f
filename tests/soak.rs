//! One minute of `georef bench-node --soak` at three times what the node sustains (in a
//! private network namespace): resources stay flat, the default log policy keeps the
//! node's log within budget, and what it does write is what a user needs.

#[path = "node_support/mod.rs"]
mod support;

use std::process::Command;
use support::*;

#[test]
fn one_minute_overload_keeps_resources_flat_and_the_log_small() {
    if !enter_netns("one_minute_overload_keeps_resources_flat_and_the_log_small") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let log = dir.path().join("node.log");
    let out = Command::new(georef_bin())
        .current_dir(root())
        .args(["bench-node", "--soak", "1", "--load", "3", "--calibrate", "5", "--sample-every", "10"])
        .args(["--detections", "2", "--points", "300", "--iterations", "2"])
        .arg("--model")
        .arg(&model)
        .arg("--log")
        .arg(&log)
        .env("RUST_LOG", "info")
        .output()
        .expect("running georef bench-node --soak");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let node_log = std::fs::read_to_string(&log).unwrap_or_default();
    eprintln!("{stdout}\n{}\n--- node log ---\n{node_log}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the soak failed (see above)");
    // The driver does not signal the node it has already stopped.
    assert!(!String::from_utf8_lossy(&out.stderr).contains("No such process"), "bench-node killed an exited node");
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| t ")).collect();
    assert_eq!(rows.len(), 6, "one row per 10 s, the last at 60 s: {rows:?}");
    // Overload really dropped frames, and the log says so.
    let last: Vec<&str> = rows.last().unwrap().split('|').map(str::trim).collect();
    let dropped: u64 = last[13].parse().expect("frames_dropped in the last row");
    assert!(dropped > 0, "3x overload dropped nothing: {}", rows.last().unwrap());
    assert!(node_log.contains("frames dropped"), "no drop warning in the log");
    assert!(node_log.contains("matched subscribers"), "peer matches are logged");
    // The noise of issues 15 and 19 is gone.
    for noise in ["not known to node", "Message size", "ROS_DISTRO", "PollEventSender", "ReaderProxy"] {
        assert!(!node_log.contains(noise), "the log still contains {noise:?}");
    }
    // A log file is read by tools, not a terminal: no colour escapes.
    assert!(!node_log.contains('\u{1b}'), "ANSI escape codes in a log written to a file");
}

/// The latency benchmark: the model-alone baseline alternates with the node frame by
/// frame, the report gives both, and the benchmark's own DDS participant leaves quietly.
#[test]
fn bench_node_pairs_each_frame_with_the_model_alone_and_exits_quietly() {
    if !enter_netns("bench_node_pairs_each_frame_with_the_model_alone_and_exits_quietly") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let out = Command::new(georef_bin())
        .current_dir(root())
        .args(["bench-node", "--detections", "2", "--points", "300", "--iterations", "2", "--frames", "6", "--duration", "1"])
        .arg("--model")
        .arg(&model)
        .output()
        .expect("running georef bench-node");
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "bench-node failed:\n{stdout}\n{stderr}");
    let paired = stdout.lines().find(|l| l.starts_with("model alone")).unwrap_or_else(|| panic!("no baseline line:\n{stdout}"));
    assert!(paired.contains("6 calls") && paired.contains("the node adds"), "{paired}");
    assert!(!stderr.contains("Cannot remove"), "endpoints dropped after their participant:\n{stderr}");
}
