#!/usr/bin/env python3
"""Issue 13's targets, checked on the JSON `georef plot metrics --json-out` writes:

    georef plot metrics --bag BAG --model config/models/georef.safetensors \
        --out /tmp/m.png --json-out /tmp/m.json
    scripts/targets.py /tmp/m.json [--reference OLD.json]

T1 no category below its initial poses on 5°2cm, 10°2cm, IoU75 or 2cm; T2 no category
loses more than 3 points from iteration 1 to the last on 5°2cm, IoU75 or 2cm, no mean
metric more than 1; T3 camera, laptop and mug gain at least 20 points of 5°, and the mug's
5°2cm is at least ICP's; T4 the mean beats ICP on every metric and its 5°2cm is at least
the initial's + 35; T5 (with `--reference`, the same bag scored by an earlier model) the
symmetric categories keep their metrics within 3 points. Prints every failing cell and
exits 1 if any target fails.
"""
import json
import sys

METRICS = [("5°2cm", "5deg2cm"), ("5°", "5deg"), ("IoU75", "iou75"), ("2cm", "2cm"), ("10°2cm", "10deg2cm"), ("IoU50", "iou50")]
KEY = dict(METRICS)


def main():
    args = sys.argv[1:]
    reference = None
    if "--reference" in args:
        i = args.index("--reference")
        reference = json.load(open(args[i + 1]))
        del args[i : i + 2]
    if len(args) != 1:
        sys.exit(__doc__)
    stages = json.load(open(args[0]))
    last = max((k for k in stages if k.startswith("GeoReF it.")), key=lambda k: int(k.split()[-1]))
    classes = list(stages["initial"]["per_class"])

    def at(doc, stage, c, m):
        s = doc[stage]
        return (s["mean"] if c == "mean" else s["per_class"][c])[KEY[m]]

    fails = {t: [] for t in ("T1", "T2", "T3", "T4", "T5")}
    for c in classes:
        for m in ("5°2cm", "10°2cm", "IoU75", "2cm"):
            a, b = at(stages, "initial", c, m), at(stages, last, c, m)
            if b < a:
                fails["T1"].append(f"{c} {m} {a:.1f} initial → {b:.1f}")
        for m in ("5°2cm", "IoU75", "2cm"):
            a, b = at(stages, "GeoReF it. 1", c, m), at(stages, last, c, m)
            if b < a - 3:
                fails["T2"].append(f"{c} {m} {a:.1f} at iteration 1 → {b:.1f}")
    for m, _ in METRICS:
        a, b = at(stages, "GeoReF it. 1", "mean", m), at(stages, last, "mean", m)
        if b < a - 1:
            fails["T2"].append(f"mean {m} {a:.1f} at iteration 1 → {b:.1f}")
    for c in ("camera", "laptop", "mug"):
        a, b = at(stages, "initial", c, "5°"), at(stages, last, c, "5°")
        if b < a + 20:
            fails["T3"].append(f"{c} 5° {a:.1f} initial → {b:.1f} (gain {b - a:.1f})")
    a, b = at(stages, "ICP", "mug", "5°2cm"), at(stages, last, "mug", "5°2cm")
    if b < a:
        fails["T3"].append(f"mug 5°2cm {b:.1f} against ICP's {a:.1f}")
    for m, _ in METRICS:
        a, b = at(stages, "ICP", "mean", m), at(stages, last, "mean", m)
        if b <= a:
            fails["T4"].append(f"mean {m} {b:.1f} against ICP's {a:.1f}")
    a, b = at(stages, "initial", "mean", "5°2cm"), at(stages, last, "mean", "5°2cm")
    if b < a + 35:
        fails["T4"].append(f"mean 5°2cm {a:.1f} initial → {b:.1f} (gain {b - a:.1f})")
    if reference is not None:
        ref_last = max((k for k in reference if k.startswith("GeoReF it.")), key=lambda k: int(k.split()[-1]))
        for c in ("bottle", "bowl", "can"):
            for m, _ in METRICS:
                a, b = at(reference, ref_last, c, m), at(stages, last, c, m)
                if b < a - 3:
                    fails["T5"].append(f"{c} {m} {a:.1f} in the reference → {b:.1f}")
    for t, cells in fails.items():
        if t == "T5" and reference is None:
            print("T5 not checked (no --reference)")
            continue
        print(f"{t} {'holds' if not cells else 'FAILS: ' + '; '.join(cells)}")
    sys.exit(1 if any(fails.values()) else 0)


if __name__ == "__main__":
    main()
