#!/usr/bin/env python3
"""Which MCAP files the official `mcap` reader accepts with CRC validation.

usage: mcap_crc_check.py FILE...

Each file is read twice: indexed (make_reader, validate_crcs=True: chunk and summary
CRCs, through the chunk indexes) and linearly (StreamReader, validate_crcs=True: chunk
and data-section CRCs, every record). Prints JSON {file: "ok" | "rejected: why"}; a
file is rejected when either read fails.
"""
import json
import sys

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader


def check(path):
    try:
        with open(path, "rb") as f:
            for _ in make_reader(f, validate_crcs=True).iter_messages():
                pass
        with open(path, "rb") as f:
            for _ in StreamReader(f, validate_crcs=True).records:
                pass
    except Exception as e:  # every failure is an answer here
        return f"rejected: {type(e).__name__}: {e}"
    return "ok"


print(json.dumps({p: check(p) for p in sys.argv[1:]}))
