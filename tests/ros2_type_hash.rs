//! The RIHS01 type hashes georef computes from its `.msg` definitions equal the ones
//! rosidl generates for the same types: the pip-installed ROS 2 Jazzy packages
//! (`.ros2-venv/share`) and the colcon build of `msg/` and `tests/ros2/vision_msgs`
//! (`.ros2-ws/install/share`), both made by `bash tests/ros2/setup.sh`.

use georef::msgs::type_hash::rihs01;
use georef::msgs::*;
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// rosidl's `<pkg>/msg/<Type>.json`, from the workspace or the venv.
fn description_file(def: &Definition) -> PathBuf {
    let rel = format!("share/{}/msg/{}.json", def.package, def.name);
    let candidates = [root().join(".ros2-ws/install").join(&rel), root().join(".ros2-venv").join(&rel)];
    candidates.iter().find(|p| p.exists()).cloned().unwrap_or_else(|| {
        panic!("no {rel} under .ros2-ws/install or .ros2-venv: run `bash tests/ros2/setup.sh` first")
    })
}

/// The hash rosidl recorded for the file's own type.
fn rosidl_hash(path: &Path, ros_name: &str) -> String {
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    json["type_hashes"]
        .as_array()
        .expect("type_hashes")
        .iter()
        .find(|h| h["type_name"] == ros_name)
        .and_then(|h| h["hash_string"].as_str())
        .unwrap_or_else(|| panic!("{} has no hash for {ros_name}", path.display()))
        .to_string()
}

#[test]
fn every_definition_hashes_as_rosidl_does() {
    let mut wrong = Vec::new();
    for def in all_definitions() {
        let ros_name = format!("{}/msg/{}", def.package, def.name);
        let expected = rosidl_hash(&description_file(def), &ros_name);
        let ours = rihs01(def).unwrap();
        if ours != expected {
            wrong.push(format!("{ros_name}: ours {ours}, rosidl {expected}"));
        }
    }
    assert!(wrong.is_empty(), "type hashes differ from rosidl's:\n{}", wrong.join("\n"));
}
