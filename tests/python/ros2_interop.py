#!/usr/bin/env python3
"""Interop with a real ROS 2 Jazzy: rclpy on rmw_fastrtps_cpp (Jazzy's default RMW)
against the georef node, in a private network namespace.

Checks what a ROS 2 user sees: the node, its topics, types and services in the graph
(no stray /clock); /rosout lines for a transient-local reader; a type-mismatched
publisher warned about, never counted as a match; parameters got, set, refused and
described, with /parameter_events; /diagnostics and markers with the default and the
sensor-data QoS; a frame published by rclpy (CameraInfo, ObjectCloudArray,
Detection3DArray from the input bag) coming back on /georef/refined and /georef/status
equal to what `georef replay` wrote for the same bag; after SIGTERM, the node, its
topics' endpoints and its services gone from rclpy's graph within 2 s.

Needs the ROS 2 venv and workspace of tests/ros2/setup.sh (source tests/ros2/env.sh).
Usage: ros2_interop.py GEOREF MODEL INPUT.mcap REPLAYED.mcap LOGFILE
"""

import os
import signal
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))

if os.environ.get("GEOREF_IN_NETNS") != "1":
    netns = os.path.join(ROOT, "tests", "netns.sh")
    os.execvp(netns, [netns, sys.executable, os.path.abspath(__file__)] + sys.argv[1:])

import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import (QoSProfile, DurabilityPolicy, ReliabilityPolicy, HistoryPolicy,  # noqa: E402
                       qos_profile_sensor_data)
from rclpy.serialization import deserialize_message  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from rcl_interfaces.msg import Log, ParameterEvent, ParameterType  # noqa: E402
from rcl_interfaces.srv import (GetParameters, SetParameters, DescribeParameters,  # noqa: E402
                                ListParameters)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402
from sensor_msgs.msg import CameraInfo  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from vision_msgs.msg import Detection3DArray  # noqa: E402
from georef_msgs.msg import ObjectCloudArray, RefinementStatus  # noqa: E402

GEOREF, MODEL, INPUT, REPLAYED, LOG = sys.argv[1:6]
NODE = "georef_refiner"
FAILURES = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what, flush=True)
    if not cond:
        FAILURES.append(what)
    return cond


def log_text():
    with open(LOG, encoding="utf-8", errors="replace") as f:
        return f.read()


def spin_until(node, pred, timeout):
    """Spins until pred() is true; returns whether it became true."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        rclpy.spin_once(node, timeout_sec=0.05)
    return pred()


def call(node, client, request, timeout=10.0):
    if not client.wait_for_service(timeout_sec=timeout):
        return None
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    return future.result()


def bag_messages(path, types):
    """(topic, message) of the bag, decoded by rclpy, for the topics in `types`."""
    out = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic in types:
                out.append((channel.topic, deserialize_message(message.data, types[channel.topic])))
    return out


def pose_of(d):
    p = d.results[0].pose.pose
    return (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
            p.orientation.z, p.orientation.w, d.bbox.size.x, d.bbox.size.y, d.bbox.size.z)


def main():
    env = dict(os.environ, RUST_LOG=os.environ.get("GEOREF_NODE_LOG", "info,rustdds=warn,ros2_client=warn"))
    log = open(LOG, "w")
    proc = subprocess.Popen(
        [GEOREF, "node", "--params", "config/georef.yaml", "-p", f"model_path:={MODEL}",
         "-p", "frame_policy:=all", "-p", "diagnostics_period:=0.5"],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=log)
    rclpy.init()
    n = rclpy.create_node("georef_checker")
    try:
        run(n, proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        n.destroy_node()
        rclpy.try_shutdown()
    if FAILURES:
        print("node log:\n" + log_text())
        print(f"{len(FAILURES)} checks failed: {FAILURES}")
        sys.exit(1)
    print("ros2 interop ok")


def run(n, proc):
    # --- discovery: node, topics, types, services -------------------------------
    check(spin_until(n, lambda: (NODE, "/") in n.get_node_names_and_namespaces(), 30),
          "rclpy sees the node /georef_refiner")
    want_pubs = {
        "/georef/refined": "vision_msgs/msg/Detection3DArray",
        "/georef/status": "georef_msgs/msg/RefinementStatus",
        "/georef/markers": "visualization_msgs/msg/MarkerArray",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
        "/rosout": "rcl_interfaces/msg/Log",
        "/parameter_events": "rcl_interfaces/msg/ParameterEvent",
    }
    want_subs = {
        "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
        "/georef/object_clouds": "georef_msgs/msg/ObjectCloudArray",
        "/georef/detections": "vision_msgs/msg/Detection3DArray",
    }
    want_srvs = {f"/{NODE}/{s}" for s in ("get_parameters", "set_parameters", "set_parameters_atomically",
                                          "list_parameters", "describe_parameters", "get_parameter_types")}

    def by_node(f):
        try:
            return {name: types for name, types in f(NODE, "/")}
        except Exception:  # the node may not be fully known yet
            return {}

    def graph_complete():
        pubs = by_node(n.get_publisher_names_and_types_by_node)
        subs = by_node(n.get_subscriber_names_and_types_by_node)
        srvs = by_node(n.get_service_names_and_types_by_node)
        return (all(pubs.get(t) == [ty] for t, ty in want_pubs.items())
                and all(subs.get(t) == [ty] for t, ty in want_subs.items()) and want_srvs <= set(srvs))

    ok = spin_until(n, graph_complete, 15)
    pubs = by_node(n.get_publisher_names_and_types_by_node)
    subs = by_node(n.get_subscriber_names_and_types_by_node)
    check(ok, f"publishers, subscriptions and services of the node: pubs={pubs} subs={subs}")
    check("/clock" not in subs and all(t != "/clock" for t, _ in n.get_topic_names_and_types()),
          "no /clock reader (the node does not use sim time)")
    hashes = {str(i.topic_type_hash) for i in n.get_publishers_info_by_topic("/georef/refined")}
    # RustDDS sends no USER_DATA in discovery, so no type hash reaches peers (see
    # launch_notes.md, "Type hashes"); tests/ros2_type_hash.rs checks the hashes themselves.
    print(f"info type hash rclpy sees on /georef/refined: {hashes}")

    # --- /rosout -----------------------------------------------------------------
    logs = []
    rosout_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
    n.create_subscription(Log, "/rosout", logs.append, rosout_qos)
    check(spin_until(n, lambda: any(m.name == NODE and "inputs /camera/camera_info" in m.msg for m in logs), 10),
          "a late transient-local /rosout reader gets the node's start-up INFO line")
    check(all(m.level >= Log.INFO for m in logs if m.name == NODE), "rosout carries INFO and above only")

    # --- a publisher of the wrong type on an input ---------------------------------
    wrong = n.create_publisher(String, "/camera/camera_info", 10)
    check(spin_until(n, lambda: "std_msgs/msg/String" in log_text() and "sensor_msgs/msg/CameraInfo" in log_text(), 10),
          "a std_msgs/String publisher on /camera/camera_info is a warning naming both types")
    check("/camera/camera_info: 1 matched publishers" not in log_text(), "... and is not counted as a match")
    n.destroy_publisher(wrong)

    # --- parameters ----------------------------------------------------------------
    get = n.create_client(GetParameters, f"/{NODE}/get_parameters")
    setp = n.create_client(SetParameters, f"/{NODE}/set_parameters")
    desc = n.create_client(DescribeParameters, f"/{NODE}/describe_parameters")
    lst = n.create_client(ListParameters, f"/{NODE}/list_parameters")
    events = []
    n.create_subscription(ParameterEvent, "/parameter_events", events.append, 100)
    r = call(n, get, GetParameters.Request(names=["iterations", "frame_policy"]))
    check(r is not None and r.values[0].integer_value == 4 and r.values[1].string_value == "all",
          f"get_parameters: iterations=4, frame_policy=all ({r and r.values})")
    r = call(n, lst, ListParameters.Request())
    check(r is not None and {"iterations", "model_path", "priors.mug"} <= set(r.result.names), "list_parameters")
    r = call(n, desc, DescribeParameters.Request(names=["iterations"]))
    check(r is not None and r.descriptors[0].type == ParameterType.PARAMETER_INTEGER
          and r.descriptors[0].description and r.descriptors[0].integer_range[0].to_value == 10,
          "describe_parameters: iterations is an integer in [1, 10] with a description")
    spin_until(n, lambda: False, 0.5)  # let /parameter_events match before the set
    r = call(n, setp, SetParameters.Request(parameters=[Parameter("iterations", value=3).to_parameter_msg()]))
    check(r is not None and r.results[0].successful, "set_parameters iterations=3 succeeds")
    r = call(n, setp, SetParameters.Request(parameters=[Parameter("iterations", value=99).to_parameter_msg()]))
    check(r is not None and not r.results[0].successful and r.results[0].reason,
          f"set_parameters iterations=99 is refused with a reason ({r and r.results[0].reason!r})")

    def event_seen():
        return any(e.node == f"/{NODE}" and any(p.name == "iterations" and p.value.integer_value == 3
                                                for p in e.changed_parameters) for e in events)
    check(spin_until(n, event_seen, 5), "/parameter_events reports iterations=3 from /georef_refiner")
    r = call(n, setp, SetParameters.Request(parameters=[Parameter("iterations", value=4).to_parameter_msg()]))
    check(r is not None and r.results[0].successful, "iterations back to 4 (what replay uses)")

    # --- outputs with the default and the sensor-data QoS --------------------------
    got = {k: [] for k in ("diag", "diag_sensor", "markers", "markers_sensor", "refined", "status")}
    n.create_subscription(DiagnosticArray, "/diagnostics", got["diag"].append, 10)
    n.create_subscription(DiagnosticArray, "/diagnostics", got["diag_sensor"].append, qos_profile_sensor_data)
    n.create_subscription(MarkerArray, "/georef/markers", got["markers"].append, 10)
    n.create_subscription(MarkerArray, "/georef/markers", got["markers_sensor"].append, qos_profile_sensor_data)
    n.create_subscription(Detection3DArray, "/georef/refined", got["refined"].append, 10)
    n.create_subscription(RefinementStatus, "/georef/status", got["status"].append, 100)
    check(spin_until(n, lambda: got["diag"] and got["diag_sensor"], 10),
          "/diagnostics arrives with the default and the sensor-data QoS")

    # --- a frame from rclpy ----------------------------------------------------------
    types = {"/camera/camera_info": CameraInfo, "/georef/object_clouds": ObjectCloudArray,
             "/georef/detections": Detection3DArray}
    frame = bag_messages(INPUT, types)
    pubs = {t: n.create_publisher(ty, t, 10) for t, ty in types.items()}
    check(spin_until(n, lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 10),
          "the node subscribes our three publishers")
    check(spin_until(n, lambda: all(f"{t}: 1 matched publishers" in log_text() for t in types), 10),
          "the node logs 1 matched publisher on each input")
    for topic, msg in frame:
        pubs[topic].publish(msg)
    expected = bag_messages(REPLAYED, {"/georef/refined": Detection3DArray, "/georef/status": RefinementStatus})
    want_refined = [m for t, m in expected if t == "/georef/refined"]
    want_status = [m for t, m in expected if t == "/georef/status"]
    check(spin_until(n, lambda: len(got["refined"]) >= len(want_refined) and len(got["status"]) >= len(want_status)
                     and got["markers"] and got["markers_sensor"], 60),
          f"refined ({len(got['refined'])}/{len(want_refined)}), statuses ({len(got['status'])}/{len(want_status)}), "
          "markers with both QoS")
    for got_r, want_r in zip(got["refined"], want_refined):
        same = (got_r.header == want_r.header and [d.id for d in got_r.detections] == [d.id for d in want_r.detections]
                and all(max(abs(a - b) for a, b in zip(pose_of(x), pose_of(y))) <= 1e-9
                        for x, y in zip(got_r.detections, want_r.detections)))
        check(same, f"/georef/refined equals georef replay's ({len(got_r.detections)} detections)")
    key = lambda s: (s.header.stamp.sec, s.header.stamp.nanosec, s.id)  # noqa: E731
    fields = lambda s: (s.header, s.id, s.class_id, s.code, s.reason, s.iterations,  # noqa: E731
                        list(s.rotation_change_deg), list(s.translation_change_m))
    check(sorted(map(fields, got["status"]), key=lambda f: (f[0].stamp.sec, f[0].stamp.nanosec, f[1]))
          == sorted(map(fields, want_status), key=lambda f: (f[0].stamp.sec, f[0].stamp.nanosec, f[1])),
          f"/georef/status equals georef replay's (all but the elapsed time; codes "
          f"{sorted((key(s)[2], s.code) for s in got['status'])})")

    # --- shutdown: the node and its endpoints leave the graph at once ----------------
    proc.send_signal(signal.SIGTERM)
    try:
        rc = proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        rc = None
    check(rc == 0, f"SIGTERM: exit code {rc}")
    stopped = time.monotonic()
    ready = n.create_client(GetParameters, f"/{NODE}/get_parameters")

    def endpoints_left():
        left = []
        for what, infos in (("/georef/refined publisher", n.get_publishers_info_by_topic("/georef/refined")),
                            ("/diagnostics publisher", n.get_publishers_info_by_topic("/diagnostics")),
                            ("/camera/camera_info subscription",
                             n.get_subscriptions_info_by_topic("/camera/camera_info"))):
            if infos:
                left.append(what)
        if ready.service_is_ready():
            left.append("get_parameters service")
        return left
    check(spin_until(n, lambda: (NODE, "/") not in n.get_node_names_and_namespaces(), 2.0),
          f"the node is gone from rclpy's graph {time.monotonic() - stopped:.2f} s after the exit")
    # Without the node's own participant goodbye (src/ros/goodbye.rs) Fast DDS kept these
    # until the participant's lease ended, 50 s later.
    check(spin_until(n, lambda: not endpoints_left(), 2.0),
          f"the node's endpoints and services are gone {time.monotonic() - stopped:.2f} s after the exit "
          f"(still listed: {endpoints_left()})")
    check("Cannot remove" not in log_text() and "Disconnected" not in log_text(),
          "no endpoint outlived the participant at shutdown")


if __name__ == "__main__":
    main()
