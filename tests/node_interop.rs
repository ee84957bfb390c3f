//! Interop with another DDS implementation: runs tests/python/node_interop.py (pip
//! `cyclonedds`) against the node, with random weights made here. The script enters
//! its own network namespace.

#[path = "node_support/mod.rs"]
mod support;

use std::process::Command;

#[test]
fn cyclonedds_publisher_gets_refined_detections_and_statuses() {
    let dir = tempfile::tempdir().unwrap();
    let model = support::random_model(dir.path());
    let out = Command::new("python3")
        .arg(support::root().join("tests/python/node_interop.py"))
        .arg(support::georef_bin())
        .args(["--ros-args", "-p", &format!("model_path:={}", model.display())])
        .output()
        .expect("running python3 (needs pip cyclonedds)");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "interop test failed:\n{text}");
    assert!(text.contains("interop ok"), "{text}");
}
