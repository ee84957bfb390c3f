#!/usr/bin/env python3
"""A damaged-input campaign against `georef replay` (issue 14), not part of CI.

usage: damage_campaign.py GEOREF_BINARY WORKDIR [--seed S] [--count N] [--frames F]

Writes a short copy of bags/demo.mcap (F frames, ~64 KiB zstd chunks) with the official
`mcap` writer, then N damaged copies of it, each with one kind of damage drawn with the
seed: a flipped byte inside a chunk's data, inside a chunk header (CRC, sizes, times), or
anywhere; a chunk's uncompressed_size or CRC set to another value; truncation; a random
block overwritten. Each is replayed (`--method icp`, 60 s limit) and judged:

- panic: exit 101 or a "panicked" message;       - hang: over the time limit;
- destroyed input: the damaged file changed;
- silent corruption: exit 0 although the output's copies of the input messages are not
  exactly the intact bag's, or its /georef/refined differs from the intact replay's;
- and for exits 3: every copied message must be byte-identical to an original.

Prints one line per bag and a summary JSON; exits 1 if any bag fails a judgement.
"""
import argparse
import hashlib
import json
import os
import random
import struct
import subprocess
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

INPUT_TOPICS = ("/camera/camera_info", "/georef/object_clouds", "/georef/detections", "/georef/ground_truth")


def short_copy(src, dst, frames):
    """The first `frames` frames (4 messages each) of `src`, rewritten in small chunks."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        w = Writer(out, chunk_size=64 * 1024, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile="ros2", library="damage_campaign")
        schemas, channels = {}, {}
        for n, (schema, channel, message) in enumerate(make_reader(f).iter_messages(log_time_order=False)):
            if n == 4 * frames:
                break
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
        w.finish()


def messages(path):
    """(topic, log_time, sequence) -> sha256 of the data, for every message."""
    out = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out[(channel.topic, message.log_time, message.sequence)] = hashlib.sha256(message.data).hexdigest()
    return out


def chunks(data):
    """Offsets of the chunk records."""
    off, out = 8, []
    while off + 9 <= len(data):
        op = data[off]
        (n,) = struct.unpack_from("<Q", data, off + 1)
        if op == 0x06:
            out.append(off)
        if op == 0x0F:
            break
        off += 9 + n
    return out


def damage(data, rng):
    b = bytearray(data)
    cs = chunks(b)
    kind = rng.choice(["chunk_data_flip", "chunk_header_flip", "any_flip", "size", "crc", "truncate", "block"])
    c = rng.choice(cs)
    (name_len,) = struct.unpack_from("<I", b, c + 37)
    start = c + 41 + name_len + 8
    (rec_len,) = struct.unpack_from("<Q", b, c + 1)
    end = c + 9 + rec_len
    if kind == "chunk_data_flip":
        b[rng.randrange(start, end)] ^= 1 << rng.randrange(8)
    elif kind == "chunk_header_flip":
        b[rng.randrange(c + 9, start)] ^= 1 << rng.randrange(8)
    elif kind == "any_flip":
        b[rng.randrange(8, len(b))] ^= 1 << rng.randrange(8)
    elif kind == "size":
        struct.pack_into("<Q", b, c + 25, rng.choice([0, 1, rng.randrange(1 << 32), (1 << 64) - 1]))
    elif kind == "crc":
        struct.pack_into("<I", b, c + 33, rng.randrange(1, 1 << 32))
    elif kind == "truncate":
        b = b[: rng.randrange(8, len(b))]
    else:
        at = rng.randrange(8, len(b) - 64)
        b[at : at + 64] = bytes(rng.randrange(256) for _ in range(64))
    return kind, bytes(b)


def replay(georef, src, dst):
    try:
        p = subprocess.run(
            [georef, "replay", src, "--out", dst, "--method", "icp"],
            capture_output=True, text=True, timeout=60,
        )
    except subprocess.TimeoutExpired:
        return None, ""
    return p.returncode, p.stdout + p.stderr


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("georef")
    ap.add_argument("workdir")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--frames", type=int, default=8)
    a = ap.parse_args()
    os.makedirs(a.workdir, exist_ok=True)
    here = os.path.dirname(os.path.abspath(__file__))
    demo = os.path.join(here, "..", "..", "bags", "demo.mcap")
    intact = os.path.join(a.workdir, "intact.mcap")
    short_copy(demo, intact, a.frames)
    want = messages(intact)
    base_out = os.path.join(a.workdir, "intact_out.mcap")
    code, log = replay(a.georef, intact, base_out)
    assert code == 0, log
    base = messages(base_out)
    base_refined = {k: v for k, v in base.items() if k[0] == "/georef/refined"}
    rng = random.Random(a.seed)
    data = open(intact, "rb").read()
    tally = {"bags": 0, "panics": 0, "hangs": 0, "silent_corruptions": 0, "destroyed_inputs": 0,
             "not_exact_copies": 0, "exit": {}, "kinds": {}}
    failed = False
    for i in range(a.count):
        kind, bad = damage(data, rng)
        src = os.path.join(a.workdir, f"bad_{i:03}.mcap")
        dst = os.path.join(a.workdir, f"out_{i:03}.mcap")
        open(src, "wb").write(bad)
        code, log = replay(a.georef, src, dst)
        verdict = []
        if code is None:
            tally["hangs"] += 1
            verdict.append("HANG")
        elif code == 101 or "panicked" in log:
            tally["panics"] += 1
            verdict.append("PANIC")
        if open(src, "rb").read() != bad:
            tally["destroyed_inputs"] += 1
            verdict.append("INPUT CHANGED")
        if code in (0, 3):
            got = messages(dst)
            copies = {k: v for k, v in got.items() if k[0] in INPUT_TOPICS}
            if any(want.get(k) != v for k, v in copies.items()):
                tally["not_exact_copies"] += 1
                verdict.append("COPY DIFFERS")
            refined = {k: v for k, v in got.items() if k[0] == "/georef/refined"}
            if code == 0 and (copies != {k: v for k, v in want.items() if k[0] in INPUT_TOPICS} or refined != base_refined):
                tally["silent_corruptions"] += 1
                verdict.append("SILENT")
        tally["bags"] += 1
        tally["exit"][str(code)] = tally["exit"].get(str(code), 0) + 1
        tally["kinds"][kind] = tally["kinds"].get(kind, 0) + 1
        failed |= bool(verdict)
        print(f"{i:03} {kind:18} exit {code} {' '.join(verdict) or 'ok'}")
        for p in (src, dst):
            if os.path.exists(p):
                os.remove(p)
    print(json.dumps(tally, sort_keys=True))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
