//! Two hosts (network namespaces joined by a veth pair, made by tests/ros2/two_hosts.sh
//! inside a private namespace): rclpy on one host discovers the node on the other with
//! the default discovery range, and does not with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST,
//! while a peer on the node's own host still does.

#[path = "node_support/mod.rs"]
mod support;
#[path = "ros2_support/mod.rs"]
mod ros2;

use std::process::Command;
use support::*;

#[test]
fn discovery_crosses_hosts_unless_the_range_is_localhost() {
    let dir = tempfile::tempdir().unwrap();
    let model = random_model(dir.path());
    let mut cmd = Command::new("bash");
    cmd.arg(root().join("tests/ros2/two_hosts.sh")).arg(georef_bin()).arg(&model).arg(ros2::python(root()));
    ros2::ros2_env(root(), &mut cmd);
    let out = cmd.output().expect("running tests/ros2/two_hosts.sh (needs root: unshare, ip netns)");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{text}");
    assert!(out.status.success() && text.contains("two hosts ok"), "two-host test failed:\n{text}");
}
