//! The live node over real DDS (each test in a private network namespace): run-time
//! parameters through the standard services, bad input and overload, clean exit.

#[path = "node_support/mod.rs"]
mod support;

use georef::msgs::georef_msgs::ObjectCloud;
use georef::status::StatusCode;
use ros2_client::ParameterValue;
use std::time::{Duration, Instant};
use support::*;

const MEAN_MUG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/nocs_models/mean_shapes/mug.ply");

fn start_node(dir: &std::path::Path, extra: &[&str]) -> (ChildGuard, std::path::PathBuf) {
    start_node_env(dir, extra, &[])
}

fn start_node_env(dir: &std::path::Path, extra: &[&str], env: &[(&str, &str)]) -> (ChildGuard, std::path::PathBuf) {
    let model = random_model(dir);
    let log = dir.join("node.log");
    let model_arg = format!("model_path:={}", model.display());
    let mut args = vec!["node", "--params", "config/georef.yaml", "--ros-args", "-p", model_arg.as_str()];
    args.extend_from_slice(extra);
    let child = ChildGuard::georef_env(&args, env, &log);
    assert!(wait_for_log(&log, "inputs /camera/camera_info", Duration::from_secs(30)), "node did not start:\n{}", std::fs::read_to_string(&log).unwrap_or_default());
    (child, log)
}

#[test]
fn parameters_change_at_run_time_and_bad_priors_are_refused() {
    if !enter_netns("parameters_change_at_run_time_and_bad_priors_are_refused") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (mut node, log) = start_node(dir.path(), &[]);
    let rig = Rig::new();
    assert!(rig.wait_matched(Duration::from_secs(20)), "no DDS match:\n{}", std::fs::read_to_string(&log).unwrap());

    // Declared with a description and a range.
    let d = rig.describe_param("iterations");
    assert!(d.description.contains("Refinement steps"), "{d:?}");
    assert_eq!((d.integer_range[0].from_value, d.integer_range[0].to_value), (1, 10));
    assert_eq!(rig.get_param("iterations"), ParameterValue::Integer(4));

    let f1 = good_frame(1, "a", 2);
    rig.send(&f1);
    let s = rig.statuses_for(&ids(&f1), Duration::from_secs(20));
    assert!(s.values().all(|s| s.code == 0 && s.iterations == 4), "{s:?}");

    let (ok, reason) = rig.set_param("iterations", ParameterValue::Integer(2));
    assert!(ok, "{reason}");
    assert_eq!(rig.get_param("iterations"), ParameterValue::Integer(2));
    let f2 = good_frame(2, "b", 2);
    rig.send(&f2);
    let s = rig.statuses_for(&ids(&f2), Duration::from_secs(20));
    assert_eq!(s.len(), 2);
    assert!(s.values().all(|s| s.code == 0 && s.iterations == 2 && s.rotation_change_deg.len() == 2), "{s:?}");

    let (ok, reason) = rig.set_param("iterations", ParameterValue::Integer(11));
    assert!(!ok && reason.contains("outside [1, 10]"), "{reason}");
    let (ok, reason) = rig.set_param("iterations", ParameterValue::String("many".into()));
    assert!(!ok, "{reason}");

    let missing = dir.path().join("missing.ply");
    let (ok, reason) = rig.set_param("priors.mug", ParameterValue::String(missing.display().to_string()));
    assert!(!ok && reason.contains("missing.ply"), "{reason}");
    let garbage = dir.path().join("garbage.ply");
    std::fs::write(&garbage, "this is not a ply file\n").unwrap();
    let (ok, reason) = rig.set_param("priors.mug", ParameterValue::String(garbage.display().to_string()));
    assert!(!ok && !reason.is_empty(), "{reason}");
    // The old prior is kept: mugs still refine.
    assert_eq!(rig.get_param("priors.mug"), ParameterValue::String("config/priors/mug.ply".into()));
    let (ok, reason) = rig.set_param("priors.mug", ParameterValue::String(MEAN_MUG.into()));
    assert!(ok, "{reason}");
    let f3 = good_frame(3, "c", 2);
    rig.send(&f3);
    let s = rig.statuses_for(&ids(&f3), Duration::from_secs(20));
    assert!(s.values().all(|s| s.code == 0 && s.iterations == 2), "{s:?}");

    let (code, took) = node.signal_and_wait("TERM", Duration::from_secs(5));
    assert_eq!(code, Some(0), "{}", std::fs::read_to_string(&log).unwrap());
    assert!(took < Duration::from_secs(1), "exit took {took:?}");
}

#[test]
fn bad_input_and_overload_give_statuses_and_the_node_keeps_running() {
    if !enter_netns("bad_input_and_overload_give_statuses_and_the_node_keeps_running") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (mut node, log) =
        start_node(dir.path(), &["-p", "queue_depth:=1", "-p", "pair_timeout_ms:=300", "-p", "diagnostics_period:=0.2"]);
    let rig = Rig::new();
    assert!(rig.wait_matched(Duration::from_secs(20)), "no DDS match:\n{}", std::fs::read_to_string(&log).unwrap());

    // One frame with every kind of bad detection next to a good one.
    let mut f = good_frame(10, "bad", 1);
    let h = f.dets.header.clone();
    f.dets.detections.push(detection(&h, "malformed", "can", [0.0, 0.0, 0.7], [0.07, 0.12, 0.07]));
    f.clouds.clouds.push(ObjectCloud { id: "malformed".into(), cloud: truncated_cloud(&h) });
    f.dets.detections.push(detection(&h, "teapot", "teapot", [0.1, 0.0, 0.7], [0.1; 3]));
    f.clouds.clouds.push(ObjectCloud {
        id: "teapot".into(),
        cloud: georef::msgs::pointcloud::encode_xyz(h.clone(), &box_points([0.1, 0.0, 0.7], [0.1; 3], 100, 3)),
    });
    f.dets.detections.push(detection(&h, "lonely", "bottle", [0.2, 0.0, 0.7], [0.07, 0.2, 0.07]));
    f.clouds.clouds.push(ObjectCloud {
        id: "orphan".into(),
        cloud: georef::msgs::pointcloud::encode_xyz(h.clone(), &box_points([0.3, 0.0, 0.7], [0.1; 3], 100, 4)),
    });
    rig.send(&f);
    let want: Vec<String> = ["bad-0", "malformed", "teapot", "lonely", "orphan"].iter().map(|s| s.to_string()).collect();
    let s = rig.statuses_for(&want, Duration::from_secs(20));
    let code = |id: &str| s.get(id).map(|s| s.code);
    assert_eq!(code("bad-0"), Some(StatusCode::Ok as u8), "{s:?}");
    assert_eq!(code("malformed"), Some(StatusCode::MalformedCloud as u8), "{s:?}");
    assert_eq!(code("teapot"), Some(StatusCode::UnknownClass as u8), "{s:?}");
    assert_eq!(code("lonely"), Some(StatusCode::NoCloud as u8), "{s:?}");
    assert_eq!(code("orphan"), Some(StatusCode::NoDetection as u8), "{s:?}");
    assert!(s.values().filter(|s| s.code != 0).all(|s| !s.reason.is_empty()));

    // Detections whose clouds never come: a timeout with a reason, counted.
    let partial = good_frame(11, "partial", 2);
    rig.dets.publish(partial.dets.clone()).unwrap();
    let s = rig.statuses_for(&ids(&partial), Duration::from_secs(10));
    assert!(s.values().all(|s| s.code == StatusCode::Timeout as u8 && !s.reason.is_empty()), "{s:?}");
    assert_eq!(s.len(), 2);
    assert!(rig.diagnostic_at_least("frames_timed_out", 1, Duration::from_secs(5)) >= 1);

    // What one frame of five costs, then a burst at ten times that rate.
    let probe = good_frame(12, "probe", 5);
    let t = Instant::now();
    rig.send(&probe);
    assert_eq!(rig.statuses_for(&ids(&probe), Duration::from_secs(20)).len(), 5);
    let per_frame = t.elapsed();
    let burst: Vec<FrameMsgs> = (0..30).map(|i| good_frame(100 + i, &format!("burst{i}"), 5)).collect();
    for f in &burst {
        rig.send(f);
        std::thread::sleep(per_frame / 10);
    }
    let all: Vec<String> = burst.iter().flat_map(ids).collect();
    let s = rig.statuses_for(&all, Duration::from_secs(60));
    assert_eq!(s.len(), all.len(), "every detection of the burst gets a status");
    let dropped = s.values().filter(|s| s.code == StatusCode::Dropped as u8).count();
    let ok = s.values().filter(|s| s.code == 0).count();
    assert_eq!(dropped + ok, all.len(), "only ok or dropped: {:?}", s.values().map(|s| s.code).collect::<Vec<_>>());
    assert!(dropped > 0 && ok > 0, "dropped {dropped}, ok {ok}");
    // The newest frame is never the one dropped under `latest`.
    assert!(burst.last().map(ids).unwrap().iter().all(|i| s[i].code == 0));
    let frames_dropped = rig.diagnostic_at_least("frames_dropped", (dropped as u64).div_ceil(5), Duration::from_secs(5));
    assert_eq!(frames_dropped * 5, dropped as u64, "diagnostics count every dropped frame");

    // Still alive and refining.
    let after = good_frame(200, "after", 2);
    rig.send(&after);
    let s = rig.statuses_for(&ids(&after), Duration::from_secs(20));
    assert!(s.len() == 2 && s.values().all(|s| s.code == 0), "{s:?}");

    let (code, took) = node.signal_and_wait("INT", Duration::from_secs(5));
    assert_eq!(code, Some(0), "{}", std::fs::read_to_string(&log).unwrap());
    assert!(took < Duration::from_secs(1), "exit took {took:?}");
}

#[test]
fn domain_id_and_localhost_discovery_range_are_honoured() {
    if !enter_netns("domain_id_and_localhost_discovery_range_are_honoured") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let env = [("ROS_DOMAIN_ID", "7"), ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")];
    let (mut node, log) = start_node_env(dir.path(), &[], &env);
    assert!(std::fs::read_to_string(&log).unwrap().contains("on domain 7 (Localhost)"));
    // This process runs alone in its namespace (see enter_netns), so the variables can be set here.
    std::env::remove_var("ROS_DOMAIN_ID");
    let other_domain = Rig::new();
    assert!(!other_domain.wait_matched(Duration::from_secs(3)), "a domain 0 participant matched the domain 7 node");
    drop(other_domain);
    for (k, v) in env {
        std::env::set_var(k, v);
    }
    let rig = Rig::new();
    assert!(rig.wait_matched(Duration::from_secs(20)), "no match on domain 7:\n{}", std::fs::read_to_string(&log).unwrap());
    let f = good_frame(1, "d7", 1);
    rig.send(&f);
    assert_eq!(rig.statuses_for(&ids(&f), Duration::from_secs(20)).values().filter(|s| s.code == 0).count(), 1);
    let (code, _) = node.signal_and_wait("TERM", Duration::from_secs(5));
    assert_eq!(code, Some(0));
}
