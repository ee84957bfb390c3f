#!/usr/bin/env python3
"""Independent check of a georef bag with the official MCAP readers.

usage: bag_check.py BAG EXPECTED.json [--jazzy-schemas]

EXPECTED.json is a list of {"topic", "log_time", "schema", "value"} in file order, as
the Rust side meant to write them (value = serde_json of the message). The bag is
decoded with `mcap` + `mcap-ros2-support` (the official Python packages) and every
message is compared field by field, by name, so a field out of order, of the wrong
type or misnamed in the Rust types shows up here. The rosbag2 layout is checked too:
profile, encodings, zstd chunks and the offered_qos_profiles YAML.

With --jazzy-schemas every schema of a standard ROS 2 type is also parsed with
`rosbags` and compared against its bundled ROS 2 Jazzy type store.
"""
import json
import math
import sys

import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(v):
    if hasattr(v, "__slots__"):
        return {k: plain(getattr(v, k)) for k in v.__slots__}
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


def same(a, b, path):
    """Compares decoded `a` with expected `b`; floats to f32 precision."""
    if isinstance(b, dict):
        if not isinstance(a, dict) or set(a) != set(b):
            raise AssertionError(f"{path}: fields {sorted(a) if isinstance(a, dict) else a!r} != {sorted(b)}")
        for k in b:
            same(a[k], b[k], f"{path}.{k}")
    elif isinstance(b, list):
        if not isinstance(a, list) or len(a) != len(b):
            raise AssertionError(f"{path}: {a!r} != {b!r}")
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{path}[{i}]")
    elif isinstance(b, bool) or isinstance(a, bool):
        if a != b:
            raise AssertionError(f"{path}: {a!r} != {b!r}")
    elif isinstance(b, float) or isinstance(a, float):
        if not math.isclose(float(a), float(b), rel_tol=1e-6, abs_tol=1e-12):
            raise AssertionError(f"{path}: {a!r} != {b!r}")
    elif a != b:
        raise AssertionError(f"{path}: {a!r} != {b!r}")


def check_jazzy(schemas):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    checked = 0
    for name, text in schemas.items():
        for tname, (consts, fields) in get_types_from_msg(text, name).items():
            if tname not in store.fielddefs:
                continue  # vision_msgs and georef_msgs are not in the Jazzy core store
            want_consts, want_fields = store.fielddefs[tname]
            if [tuple(c) for c in consts] != [tuple(c) for c in want_consts]:
                raise AssertionError(f"{tname} (in {name}): constants {consts} != Jazzy {want_consts}")
            if fields != want_fields:
                raise AssertionError(f"{tname} (in {name}): fields {fields} != Jazzy {want_fields}")
            checked += 1
    return checked


def main():
    bag, expected_path = sys.argv[1], sys.argv[2]
    expected = json.load(open(expected_path))
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2", header.profile
        summary = reader.get_summary()
        assert summary.chunk_indexes, "no chunks"
        for ci in summary.chunk_indexes:
            assert ci.compression == "zstd", ci.compression
        schemas = {}
        for s in summary.schemas.values():
            assert s.encoding == "ros2msg", s.encoding
            schemas[s.name] = s.data.decode()
        for c in summary.channels.values():
            assert c.message_encoding == "cdr", c.message_encoding
            qos = yaml.safe_load(c.metadata["offered_qos_profiles"])
            assert isinstance(qos, list) and qos, qos
            for p in qos:
                assert p["history"] in ("keep_last", "keep_all"), p
                assert p["reliability"] in ("reliable", "best_effort"), p
                assert p["durability"] in ("volatile", "transient_local"), p
                assert isinstance(p["depth"], int) and p["deadline"]["sec"] >= 0, p
        got = list(reader.iter_decoded_messages(log_time_order=False))
    assert len(got) == len(expected), f"{len(got)} messages decoded, {len(expected)} expected"
    for i, ((schema, channel, message, decoded), want) in enumerate(zip(got, expected)):
        where = f"message {i} on {channel.topic}"
        assert channel.topic == want["topic"], f"{where}: topic != {want['topic']}"
        assert schema.name == want["schema"], f"{where}: schema {schema.name} != {want['schema']}"
        assert message.log_time == want["log_time"], f"{where}: log_time {message.log_time}"
        assert message.data[:4] == b"\x00\x01\x00\x00", f"{where}: encapsulation {message.data[:4]!r}"
        same(plain(decoded), want["value"], where)
    extra = ""
    if "--jazzy-schemas" in sys.argv:
        extra = f", {check_jazzy(schemas)} definitions match ROS 2 Jazzy"
    print(f"bag_check: {len(got)} messages on {len(summary.channels)} channels decoded and equal{extra}")


if __name__ == "__main__":
    try:
        main()
    except AssertionError as e:
        print(f"bag_check FAILED: {e}", file=sys.stderr)
        sys.exit(1)
