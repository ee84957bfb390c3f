#!/usr/bin/env python3
"""Independent check of a rosbag2 directory with the `rosbags` library.

usage: rosbag2_dir_check.py DIR

Opens DIR with rosbags' rosbag2 Reader (it parses metadata.yaml and reads the MCAP
files itself), decodes every message with rosbags' own CDR deserializer (types not in
its bundled Jazzy store are registered from the schema texts in the MCAP files, read
with the official `mcap` package), and checks the metadata against what is there:
message_count, per-topic counts, types, starting_time and duration. Prints JSON:
{"counts": {topic: n}, "types": {topic: type}, "message_count": n}.
"""
import json
import re
import sys
from pathlib import Path

import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def types_of(name, text):
    """The types of a ros2msg schema: the main definition, then `MSG: pkg/Type` parts."""
    parts = re.split(r"^=+\s*$", text, flags=re.M)
    types = dict(get_types_from_msg(parts[0], name))
    for part in parts[1:]:
        head, _, body = part.strip("\n").partition("\n")
        sub = re.match(r"MSG: (\S+)", head).group(1)
        if "/msg/" not in sub:
            sub = sub.replace("/", "/msg/", 1)
        types.update(get_types_from_msg(body, sub))
    return types


def main():
    bag = Path(sys.argv[1])
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap", meta["storage_identifier"]
    assert meta["version"] >= 5, meta["version"]
    store = get_typestore(Stores.ROS2_JAZZY)
    extra = {}
    for name in meta["relative_file_paths"]:
        with open(bag / name, "rb") as f:
            summary = make_reader(f).get_summary()
            for schema in summary.schemas.values():
                for tname, fields in types_of(schema.name, schema.data.decode()).items():
                    if tname not in store.fielddefs:
                        extra[tname] = fields
    store.register(extra)
    counts, types, times = {}, {}, []
    with Reader(bag) as reader:
        for conn, t, raw in reader.messages():
            store.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            types[conn.topic] = conn.msgtype
            times.append(t)
        declared = {c.topic: c.msgcount for c in reader.connections}
        assert declared == counts, f"metadata counts {declared} != messages {counts}"
        assert reader.message_count == len(times), (reader.message_count, len(times))
        for c in reader.connections:
            assert c.ext.serialization_format == "cdr"
            assert c.ext.offered_qos_profiles, f"{c.topic}: no offered_qos_profiles"
    assert meta["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert meta["duration"]["nanoseconds"] == max(times) - min(times)
    assert sum(f["message_count"] for f in meta["files"]) == len(times)
    print(json.dumps({"counts": counts, "types": types, "message_count": len(times)}))


if __name__ == "__main__":
    main()
