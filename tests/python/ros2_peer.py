#!/usr/bin/env python3
"""A ROS 2 peer for the two-host test (tests/ros2/two_hosts.sh): rclpy waits for the
georef node in its graph and for its /diagnostics.

    ros2_peer.py sees    exit 0 once it sees the node and a /diagnostics message (<= 30 s)
    ros2_peer.py blind   exit 0 if it sees neither within 6 s (the node is out of range)
"""

import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray

mode = sys.argv[1]
rclpy.init()
n = rclpy.create_node("peer")
msgs = []
n.create_subscription(DiagnosticArray, "/diagnostics", msgs.append, 10)
end = time.monotonic() + (30 if mode == "sees" else 6)
seen = False
while time.monotonic() < end:
    rclpy.spin_once(n, timeout_sec=0.1)
    seen = seen or ("georef_refiner", "/") in n.get_node_names_and_namespaces()
    if mode == "sees" and seen and msgs:
        break
print(f"peer ({mode}): node seen: {seen}, /diagnostics messages: {len(msgs)}", flush=True)
n.destroy_node()
rclpy.try_shutdown()
ok = (seen and msgs) if mode == "sees" else (not seen and not msgs)
sys.exit(0 if ok else 1)
