//! Interop with a real ROS 2 Jazzy: tests/python/ros2_interop.py (rclpy on
//! rmw_fastrtps_cpp) against the node, in a private network namespace. The frame it
//! publishes must come back as `georef replay` refines the same bag.

#[path = "node_support/mod.rs"]
mod support;
#[path = "ros2_support/mod.rs"]
mod ros2;

use georef::bag::BagWriter;
use georef::msgs::georef_msgs::ObjectCloud;
use georef::msgs::pointcloud::encode_xyz;
use support::*;

#[test]
fn rclpy_sees_the_node_and_gets_frames_refined_as_replay_does() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = random_model(d);
    // One frame: three good detections and one of a class without a prior.
    let input = d.join("in.mcap");
    let mut frame = good_frame(7, "r", 3);
    let h = frame.dets.header.clone();
    let (center, size) = ([0.25, 0.0, 0.8], [0.1, 0.1, 0.1]);
    frame.dets.detections.push(detection(&h, "r-teapot", "teapot", center, size));
    frame.clouds.clouds.push(ObjectCloud { id: "r-teapot".into(), cloud: encode_xyz(h.clone(), &box_points(center, size, 300, 9)) });
    let mut w = BagWriter::create(&input).unwrap();
    let t0 = 7_000_000_000u64;
    w.write("/camera/camera_info", t0, &frame.info).unwrap();
    w.write("/georef/object_clouds", t0, &frame.clouds).unwrap();
    w.write("/georef/detections", t0, &frame.dets).unwrap();
    w.finish().unwrap();

    let replayed = d.join("replay.mcap");
    replay(&input, &replayed, &model, &[]);

    let log = d.join("node.log");
    let out = ros2::ros2_python(root(), "ros2_interop.py")
        .args([georef_bin().as_os_str(), model.as_os_str(), input.as_os_str(), replayed.as_os_str(), log.as_os_str()])
        .output()
        .expect("running the ROS 2 venv's python");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    println!("{text}");
    assert!(out.status.success() && text.contains("ros2 interop ok"), "rclpy interop failed:\n{text}");
}
