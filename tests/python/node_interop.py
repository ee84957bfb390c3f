#!/usr/bin/env python3
"""Interop: a CycloneDDS participant (another DDS vendor) feeds the georef node.

It publishes camera_info, object clouds and detections with the ROS 2 wire naming
(topics rt/<name>, types pkg::msg::dds_::Type_, IDL structs mirroring the .msg files)
and checks that every detection comes back on rt/georef/refined and rt/georef/status:
good ones refined (code OK, same ids, the input's header), an unknown class and a
detection without a cloud with their failure codes. Then SIGTERM must end the node
cleanly within a second.

Runs itself inside a private network namespace (tests/netns.sh). Needs pip
`cyclonedds` (its wheel bundles the C library). Usage:
    python3 tests/python/node_interop.py [path/to/georef]
"""

import math
import os
import random
import signal
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))

if os.environ.get("GEOREF_IN_NETNS") != "1":
    os.execvp(os.path.join(ROOT, "tests", "netns.sh"),
              [os.path.join(ROOT, "tests", "netns.sh"), sys.executable, os.path.abspath(__file__)] + sys.argv[1:])

# Cyclone must use the namespace's loopback, with multicast, for SPDP.
os.environ.setdefault(
    "CYCLONEDDS_URI",
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name=\"lo\" multicast=\"true\"/>"
    "</Interfaces></General></Domain></CycloneDDS>",
)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

sys.path.insert(0, HERE)
import node_idl as m  # noqa: E402  (the IDL mirror of our messages)

GEOREF = sys.argv[1] if len(sys.argv) > 1 else os.environ.get(
    "GEOREF_BIN", os.path.join(ROOT, "target", "debug", "georef"))


def box_points(center, size, n, rng):
    """Points on the faces of an axis-aligned box (identity rotation), camera frame."""
    pts = []
    for _ in range(n):
        p = [rng.uniform(-0.5, 0.5) * s for s in size]
        axis = rng.randrange(3)
        p[axis] = math.copysign(0.5 * size[axis], rng.uniform(-1, 1))
        pts.append([c + o for c, o in zip(center, p)])
    return pts


def cloud(header, pts):
    data = b"".join(struct.pack("<fff", *p) for p in pts)
    return m.PointCloud2(
        header=header, height=1, width=len(pts),
        fields=[m.PointField(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")],
        is_bigendian=False, point_step=12, row_step=12 * len(pts), data=list(data), is_dense=True)


def detection(header, det_id, cls, center, size):
    pose = m.Pose(position=m.Point(*center), orientation=m.Quaternion(0.0, 0.0, 0.0, 1.0))
    return m.Detection3D(
        header=header,
        results=[m.ObjectHypothesisWithPose(
            hypothesis=m.ObjectHypothesis(class_id=cls, score=0.9),
            pose=m.PoseWithCovariance(pose=pose, covariance=[0.0] * 36))],
        bbox=m.BoundingBox3D(center=pose, size=m.Vector3(*size)),
        id=det_id)


def main():
    rng = random.Random(7)
    log = tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False)
    node = subprocess.Popen(
        [GEOREF, "node", "--params", os.path.join(ROOT, "config", "georef.yaml")] + sys.argv[2:],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log, env=dict(os.environ, RUST_LOG="info"))
    try:
        dp = DomainParticipant(0)
        qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10),
                  Policy.Durability.Volatile)
        w_info = DataWriter(dp, Topic(dp, "rt/camera/camera_info", m.CameraInfo), qos=qos)
        w_clouds = DataWriter(dp, Topic(dp, "rt/georef/object_clouds", m.ObjectCloudArray), qos=qos)
        w_dets = DataWriter(dp, Topic(dp, "rt/georef/detections", m.Detection3DArray), qos=qos)
        # Statuses come one per detection (12 here) on a keyless topic: a KeepLast(10)
        # reader would overwrite the oldest before we take them. Keep them all.
        in_qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll,
                     Policy.Durability.Volatile)
        r_refined = DataReader(dp, Topic(dp, "rt/georef/refined", m.Detection3DArray), qos=in_qos)
        r_status = DataReader(dp, Topic(dp, "rt/georef/status", m.RefinementStatus), qos=in_qos)

        deadline = time.time() + 20
        writers, readers = (w_info, w_clouds, w_dets), (r_refined, r_status)
        while time.time() < deadline:
            if node.poll() is not None:
                raise SystemExit("node exited early:\n" + open(log.name).read())
            if all(len(w.get_matched_subscriptions()) > 0 for w in writers) and \
                    all(len(r.get_matched_publications()) > 0 for r in readers):
                break
            time.sleep(0.1)
        else:
            raise SystemExit("no DDS match with the node within 20 s:\n" + open(log.name).read())
        # Discovery is not symmetric: our writers seeing the node's readers does not mean
        # the node's readers have matched our writers yet, and a volatile reader never gets
        # what was written before its match. Wait for the node to log its own side.
        needed = [f"{t}: 1 matched {w}" for t, w in [
            ("/camera/camera_info", "publishers"), ("/georef/object_clouds", "publishers"),
            ("/georef/detections", "publishers"), ("/georef/refined", "subscribers"),
            ("/georef/status", "subscribers")]]
        while not all(n in open(log.name).read() for n in needed):
            if time.time() > deadline:
                raise SystemExit("the node did not match us within 20 s:\n" + open(log.name).read())
            time.sleep(0.05)

        # The latest camera_info serves every frame: one ahead of the frames.
        w_info.write(m.camera_info(m.Header(stamp=m.Time(sec=99, nanosec=0), frame_id="camera")))
        time.sleep(0.2)
        expected_ok, expected_fail = set(), {}
        frames = 3
        for f in range(frames):
            stamp = m.Time(sec=100 + f, nanosec=500)
            header = m.Header(stamp=stamp, frame_id="camera")
            dets, clouds = [], []
            for k, cls in enumerate(["mug", "bowl"]):
                center, size = [0.05 * k - 0.02, 0.01, 0.6 + 0.05 * f], [0.12, 0.1, 0.09]
                did = f"f{f}-{cls}"
                dets.append(detection(header, did, cls, center, size))
                clouds.append(m.ObjectCloud(id=did, cloud=cloud(header, box_points(center, size, 300, rng))))
                expected_ok.add(did)
            # An unknown class, and a detection whose cloud never comes.
            dets.append(detection(header, f"f{f}-teapot", "teapot", [0, 0, 0.7], [0.1, 0.1, 0.1]))
            clouds.append(m.ObjectCloud(id=f"f{f}-teapot", cloud=cloud(header, box_points([0, 0, 0.7], [0.1] * 3, 100, rng))))
            expected_fail[f"f{f}-teapot"] = 2  # UNKNOWN_CLASS
            dets.append(detection(header, f"f{f}-lonely", "can", [0, 0.1, 0.7], [0.07, 0.12, 0.07]))
            expected_fail[f"f{f}-lonely"] = 5  # NO_CLOUD
            w_info.write(m.camera_info(header))
            w_clouds.write(m.ObjectCloudArray(header=header, clouds=clouds))
            w_dets.write(m.Detection3DArray(header=header, detections=dets))
            time.sleep(0.05)

        refined, statuses = {}, {}
        deadline = time.time() + 30
        want = len(expected_ok) + len(expected_fail)
        while time.time() < deadline and len(statuses) < want:
            for a in r_refined.take(N=100):
                for d in a.detections:
                    refined[d.id] = (a.header, d)
            for s in r_status.take(N=100):
                statuses[s.id] = s
            time.sleep(0.05)

        missing = sorted((set(expected_ok) | set(expected_fail)) - set(statuses))
        assert not missing, f"no status for {missing}; got {sorted(statuses)}\n" + open(log.name).read()
        for did in expected_ok:
            s = statuses[did]
            assert s.code == 0, f"{did}: code {s.code} ({s.reason})"
            assert s.iterations == 4, f"{did}: {s.iterations} iterations"
            assert len(s.rotation_change_deg) == 4
            assert did in refined, f"{did} not in refined detections"
            header, d = refined[did]
            assert header.stamp.sec == int(did[1]) + 100 and header.frame_id == "camera"
            p = d.results[0].pose.pose.position
            assert all(math.isfinite(v) for v in (p.x, p.y, p.z))
            assert all(v > 0 for v in (d.bbox.size.x, d.bbox.size.y, d.bbox.size.z))
            assert d.results[0].hypothesis.class_id in ("mug", "bowl")
        for did, code in expected_fail.items():
            assert statuses[did].code == code, f"{did}: code {statuses[did].code}, want {code} ({statuses[did].reason})"
            assert statuses[did].reason, f"{did}: failure without a reason"

        node.send_signal(signal.SIGTERM)
        t0 = time.time()
        rc = node.wait(timeout=5)
        took = time.time() - t0
        assert rc == 0, f"node exit code {rc}\n" + open(log.name).read()
        assert took < 1.0, f"node took {took:.2f} s to exit after SIGTERM"
        print(f"interop ok: {len(expected_ok)} refined, {len(expected_fail)} failures with codes, exit in {took:.2f} s")
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()


if __name__ == "__main__":
    main()
