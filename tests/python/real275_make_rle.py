"""Writes tests/data/real275/rle_pycocotools.json: pycocotools' view of COCO masks.

For every segmentation of the mini fixture's initial-pose file: pycocotools' area and
bbox, and the uncompressed run lengths of the mask it decodes. Plus a few random
masks (many runs, a full and an empty mask) that pycocotools encodes, with the same
facts. The Rust RLE tests decode the compressed strings and compare.

    pip install numpy pycocotools
    python3 tests/python/real275_make_rle.py ../shared/fixtures/real275_mini tests/data/real275
"""
import json
import os
import sys

import numpy as np
from pycocotools import mask as mu


def runs(m):
    flat = np.asfortranarray(m).reshape(-1, order="F")
    out, cur, n = [], 0, 0
    for v in flat:
        if v != cur:
            out.append(n)
            cur, n = v, 0
        n += 1
    out.append(n)
    return [int(x) for x in out]


def entry(name, rle):
    m = mu.decode(rle)
    return {
        "name": name,
        "size": rle["size"],
        "counts": rle["counts"].decode() if isinstance(rle["counts"], bytes) else rle["counts"],
        "area": int(mu.area(rle)),
        "bbox": [float(x) for x in mu.toBbox(rle)],
        "runs": runs(m),
        "set_pixels_row_major": int(m.sum()),
    }


def main(fixture, out):
    init = json.load(open(os.path.join(fixture, "test_init_poses", "init_pose_spd_nocs_real.json")))
    entries = []
    for key in sorted(init):
        for k, d in enumerate(init[key]):
            entries.append(entry(f"{key}/{k}", d["segmentation"]))
    rng = np.random.default_rng(7)
    specials = {
        "noise_37x53": (rng.random((37, 53)) < 0.4),
        "blocks_480x640": np.kron(rng.random((12, 16)) < 0.5, np.ones((40, 40))),
        "full_5x4": np.ones((5, 4)),
        "empty_5x4": np.zeros((5, 4)),
    }
    for name, m in specials.items():
        rle = mu.encode(np.asfortranarray(m.astype(np.uint8)))
        entries.append(entry(name, rle))
    with open(os.path.join(out, "rle_pycocotools.json"), "w") as f:
        json.dump(entries, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
