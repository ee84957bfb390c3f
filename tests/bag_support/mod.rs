//! Shared by the bag, msgs and replay tests: running the Python checkers.
#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

/// Runs `tests/python/<script>` with python3 and fails the test with its output unless
/// it exits 0. The checkers need pip packages `mcap`, `mcap-ros2-support`, `rosbags`
/// and `pyyaml`; a missing one fails (CI installs them), it is never skipped.
pub fn run_python(script: &str, args: &[&Path]) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(script);
    let out = Command::new("python3")
        .arg(&path)
        .args(args)
        .output()
        .expect("python3 must be installed to run the bag checks");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{script} failed:\n{stdout}\n{stderr}");
    stdout
}
