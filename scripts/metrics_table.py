#!/usr/bin/env python3
"""The per-category tables of docs/training.md ("initial → iteration 1 → **iteration 4** /
ICP") from the JSON `georef plot metrics --json-out` writes:

    georef plot metrics --bag bags/bench.mcap --model config/models/georef.safetensors \
        --out /tmp/m.png --json-out /tmp/m.json
    scripts/metrics_table.py /tmp/m.json
"""
import json
import sys

METRICS = [("5°2cm", "5deg2cm"), ("5°", "5deg"), ("IoU75", "iou75"), ("2cm", "2cm"), ("10°2cm", "10deg2cm"), ("IoU50", "iou50")]


def main():
    stages = json.load(open(sys.argv[1]))
    last = max(k for k in stages if k.startswith("GeoReF it."))
    classes = list(stages["initial"]["per_class"]) + ["mean"]
    print("| class | " + " | ".join(m for m, _ in METRICS) + " |")
    print("|---|" + "---|" * len(METRICS))
    for c in classes:
        def at(stage, key):
            s = stages[stage]
            return (s["mean"] if c == "mean" else s["per_class"][c])[key]
        cells = [f"{at('initial', k):.1f} → {at('GeoReF it. 1', k):.1f} → **{at(last, k):.1f}** / {at('ICP', k):.1f}" for _, k in METRICS]
        print(f"| {c} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
