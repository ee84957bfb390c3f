//! Shared by the real-ROS-2 tests: the pip-installed ROS 2 Jazzy of tests/ros2/setup.sh.
#![allow(dead_code)] // each test file uses a different part

use std::path::{Path, PathBuf};
use std::process::Command;

/// The ROS 2 venv's Python (asserting that tests/ros2/setup.sh has run).
pub fn python(root: &Path) -> PathBuf {
    let python = root.join(".ros2-venv/bin/python");
    assert!(
        python.exists() && root.join(".ros2-ws/install/share/georef_msgs").exists(),
        "no ROS 2 venv or workspace: run `bash tests/ros2/setup.sh` first"
    );
    python
}

/// Gives `cmd` the environment of tests/ros2/env.sh: Jazzy and the colcon workspace on
/// the paths, rmw_fastrtps_cpp, and no ROS_* variables of the caller's.
pub fn ros2_env(root: &Path, cmd: &mut Command) {
    let venv = root.join(".ros2-venv");
    let install = root.join(".ros2-ws/install");
    cmd.current_dir(root)
        .env("AMENT_PREFIX_PATH", format!("{}:{}", install.display(), venv.display()))
        .env("LD_LIBRARY_PATH", format!("{}:{}", install.join("lib").display(), venv.join("lib").display()))
        .env("PYTHONPATH", install.join("lib/python3.11/site-packages"))
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .env_remove("ROS_DOMAIN_ID")
        .env_remove("ROS_AUTOMATIC_DISCOVERY_RANGE")
        .env_remove("ROS_LOCALHOST_ONLY");
}

/// The ROS 2 venv's Python running tests/python/`script`, with [`ros2_env`].
pub fn ros2_python(root: &Path, script: &str) -> Command {
    let mut cmd = Command::new(python(root));
    cmd.arg(root.join("tests/python").join(script));
    ros2_env(root, &mut cmd);
    cmd
}
