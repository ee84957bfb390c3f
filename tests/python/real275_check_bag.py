#!/usr/bin/env python3
"""Checks a `georef convert-real275` bag of the mini fixture with the official readers.

usage: real275_check_bag.py BAG FIXTURE_EXPECTED.json

Decodes every message with `mcap` + `mcap-ros2-support` and compares with the
fixture's expected.json (written independently of the converter): per frame one
camera_info, object-cloud array, detection array and ground-truth array with one
header stamp; detection ids scene_N/XXXX/k with clouds of the same ids; point counts
exactly; initial and ground-truth poses and sizes to 1e-6; mug handle visibility;
false positives without ground truth. Prints one line per frame.
"""
import json
import math
import struct
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

TOPICS = {
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/georef/object_clouds": "georef_msgs/msg/ObjectCloudArray",
    "/georef/detections": "vision_msgs/msg/Detection3DArray",
    "/georef/ground_truth": "vision_msgs/msg/Detection3DArray",
}


def rot(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


def close(a, b, what, tol=1e-6):
    fa, fb = _flat(a), _flat(b)
    assert len(fa) == len(fb), what
    for x, y in zip(fa, fb):
        assert abs(x - y) <= tol, f"{what}: {a} vs {b}"


def _flat(v):
    return [x for r in v for x in _flat(r)] if isinstance(v, (list, tuple)) else [float(v)]


def pose_of(d):
    p = d.results[0].pose.pose
    c = d.bbox.center
    assert (p.position.x, p.position.y, p.position.z) == (c.position.x, c.position.y, c.position.z)
    return rot(p.orientation), [p.position.x, p.position.y, p.position.z], [d.bbox.size.x, d.bbox.size.y, d.bbox.size.z]


def points(cloud):
    names = {f.name: f for f in cloud.fields}
    assert all(names[a].datatype == 7 for a in "xyz"), "FLOAT32 x y z"
    n = cloud.width * cloud.height
    assert len(cloud.data) >= n * cloud.point_step
    out = []
    for i in range(n):
        base = i * cloud.point_step
        out.append([struct.unpack_from("<f", cloud.data, base + names[a].offset)[0] for a in "xyz"])
    return out


def main(bag, expected_path):
    expected = json.load(open(expected_path))
    fx, fy, cx, cy = expected["intrinsics"]
    frames = {}
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, msg in reader.iter_decoded_messages():
            assert TOPICS[channel.topic] == schema.name, (channel.topic, schema.name)
            assert channel.message_encoding == "cdr"
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            assert message.log_time == stamp[0] * 10**9 + stamp[1]
            frames.setdefault(stamp, {})[channel.topic] = msg
    assert len(frames) == len(expected["frames"]), sorted(frames)
    for key, exp in expected["frames"].items():
        scene, frame = key.split("/")
        stamp = (int(scene[len("scene_"):]) * 1000 + int(frame) // 10, (int(frame) % 10) * 100_000_000)
        msgs = frames[stamp]
        assert set(msgs) == set(TOPICS), (key, sorted(msgs))
        info = msgs["/camera/camera_info"]
        close([info.k[0], info.k[4], info.k[2], info.k[5]], [fx, fy, cx, cy], "intrinsics", 0)
        assert (info.width, info.height) == (640, 480)
        clouds = {c.id: c.cloud for c in msgs["/georef/object_clouds"].clouds}
        dets = msgs["/georef/detections"].detections
        gts = {g.id: g for g in msgs["/georef/ground_truth"].detections}
        assert len(gts) == len(msgs["/georef/ground_truth"].detections) == exp["num_ground_truth"], key
        assert [d.id for d in dets] == [f"{key}/{k}" for k in range(len(exp["detections"]))]
        assert sorted(clouds) == sorted(d.id for d in dets)
        total = 0
        for d, e in zip(dets, exp["detections"]):
            assert d.results[0].hypothesis.class_id == e["class"], d.id
            assert abs(d.results[0].hypothesis.score - e["score"]) <= 1e-12
            pts = points(clouds[d.id])
            assert len(pts) == e["num_points"], (d.id, len(pts), e["num_points"])
            for x, y, z in pts:
                # Each point back-projects onto a pixel centre of the 640x480 image.
                u, v = x * fx / z + cx, y * fy / z + cy
                assert z > 0 and abs(u - round(u)) < 2e-3 and abs(v - round(v)) < 2e-3, (d.id, u, v)
            total += len(pts)
            if e.get("false_positive"):
                assert d.id not in gts, f"{d.id} is a false positive but has ground truth"
                continue
            r, t, s = pose_of(d)
            close(r, e["init_rotation"], d.id + " init rotation")
            close(t, e["init_translation"], d.id + " init translation")
            close(s, e["init_size"], d.id + " init size")
            g = gts[d.id]
            assert g.results[0].hypothesis.class_id == e["class"] and g.results[0].hypothesis.score == 1.0
            r, t, s = pose_of(g)
            close(r, e["gt_rotation"], d.id + " gt rotation")
            close(t, e["gt_translation"], d.id + " gt translation")
            close(s, e["gt_size"], d.id + " gt size")
            if e["class"] == "mug":
                h = g.results[1].hypothesis
                assert h.class_id == "handle_visible" and h.score == (1.0 if e["handle_visible"] else 0.0)
            else:
                assert len(g.results) == 1
        print(f"{key}: {len(dets)} detections, {len(gts)} ground truth, {total} points ok")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
