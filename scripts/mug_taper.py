#!/usr/bin/env python3
"""How much each REAL275 mug model's body widens towards its rim, against the mug prior
(docs/training.md, "Session 21"): the half-width across the handle's plane (z) near the
bottom (15 % of the height), the middle and near the rim (85 %), and the taper angle
between the bottom and the rim slices. Needs numpy (the test venv has it):

    .venv/bin/python scripts/mug_taper.py
"""
import glob
import os

import numpy as np

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../shared/data/nocs_models")


def ply_points(path):
    """The vertices of a binary little-endian float x, y, z PLY."""
    raw = open(path, "rb").read()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode()
    n = int(next(l for l in header.splitlines() if l.startswith("element vertex")).split()[2])
    return np.frombuffer(raw[end:end + 12 * n], dtype="<f4").reshape(n, 3).astype(float)


def main():
    files = sorted(glob.glob(f"{DATA}/instances/*/mug*.ply")) + [f"{DATA}/mean_shapes/mug.ply"]
    print(f"{'split':12} {'model':22} {'half-width z, bottom / middle / rim':>36} {'taper °':>8}")
    for path in files:
        p = ply_points(path)
        p -= (p.max(0) + p.min(0)) / 2
        low, high = p[:, 1].min(), p[:, 1].max()
        height = high - low
        widths = []
        for frac in (0.15, 0.5, 0.85):
            y = low + frac * height
            ring = p[np.abs(p[:, 1] - y) < 0.04 * height]
            widths.append((ring[:, 2].max() - ring[:, 2].min()) / 2)
        taper = np.degrees(np.arctan((widths[2] - widths[0]) / (0.7 * height)))
        split = os.path.basename(os.path.dirname(path))
        cells = " / ".join(f"{w:.3f}" for w in widths)
        print(f"{split:12} {os.path.basename(path)[:-4]:22} {cells:>36} {taper:+8.1f}")


if __name__ == "__main__":
    main()
