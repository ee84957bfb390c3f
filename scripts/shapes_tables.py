#!/usr/bin/env python3
"""The instance-shape tables of docs/training.md, "Session 20", from the per-detection
output of `examples/shapes_probe.rs` (one TSV per bag):

    for b in runs/val-train-default runs/val-train-detector runs/val-train-novel \
             runs/val-test-s16 bags/bench; do
      cargo run --release --example shapes_probe -- $b.mcap > /tmp/shapes-$(basename $b).tsv
    done
    scripts/shapes_tables.py --train /tmp/shapes-val-train-*.tsv \
        --test /tmp/shapes-val-test-s16.tsv /tmp/shapes-bench.tsv

For each camera, laptop and mug it takes the fit with the lowest cost among a set of
candidates and reports the share of detections within 5°, the mean error truncated at
20° and the share beyond 15° (whole turn). On the train bags each detection's own instance (recognised by its
true size, as `calibrate::own_shape` does) is left out, and the margins are those
`georef calibrate` searches. `--choose-by` takes the probe's output of a cheaper fit for
the train bags, in the same order (e.g. `ITERATIONS=10 DECAY=0.8`): the shape is chosen
by its costs and scored with the full fit's errors.
"""
import argparse
import collections
import csv
import json
import math
import pathlib

INDEX = pathlib.Path(__file__).resolve().parent.parent / "config/priors/shapes/shapes.json"
MARGINS = [0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05]
CATEGORIES = ["camera", "laptop", "mug"]


def num(x):
    try:
        return float(x)
    except ValueError:
        return math.nan


def detections(paths):
    """Each detection's rows (one per shape), keyed by shape name."""
    out = []
    for path in paths:
        by_id = collections.OrderedDict()
        for row in csv.DictReader(open(path), delimiter="\t"):
            by_id.setdefault(row["id"], {})[row["template"]] = row
        out.extend(by_id.values())
    return out


def own(index, category, size):
    for name, e in index.items():
        if e["category"] == category and all(abs(a - b) <= 1e-3 * b for a, b in zip(size, e["size_m"])):
            return "train:" + name
    return None


def chosen(rows, names, margin, costs=None):
    """The error of the fit the refiner would use: the best shape if its cost (from
    `costs`, default `rows`) undercuts the prior's by `margin`, else the prior's; the
    network's without a fit."""
    costs = costs or rows
    net = num(next(iter(rows.values()))["net"])
    err = lambda n: net if math.isnan(num(rows[n]["err"])) else num(rows[n]["err"])
    fitted = [n for n in names if not math.isnan(num(costs[n]["cost"]))]
    shapes = [n for n in fitted if n != "prior"]
    best = min(shapes, key=lambda n: num(costs[n]["cost"])) if shapes else None
    if "prior" in fitted and (best is None or num(costs[best]["cost"]) >= num(costs["prior"]["cost"]) - margin):
        return err("prior")
    return err(best) if best else net


def summary(errors):
    n = len(errors)
    return (f"{100 * sum(e < 5 for e in errors) / n:5.1f} % / {sum(min(e, 20) for e in errors) / n:5.2f}°"
            f" / {100 * sum(e > 15 for e in errors) / n:4.1f} % over 15°")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", required=True)
    ap.add_argument("--test", nargs="+", required=True)
    ap.add_argument("--choose-by", nargs="+", default=None)
    args = ap.parse_args()
    index = json.load(open(INDEX))
    train, test = detections(args.train), detections(args.test)
    cheap = detections(args.choose_by) if args.choose_by else None
    print("within 5° / mean error truncated at 20° / beyond 15°, whole turn")
    for category in CATEGORIES:
        print(f"## {category}")
        tests = [d for d in test if next(iter(d.values()))["category"] == category]
        pairs = [(d, c) for d, c in zip(train, cheap or train) if next(iter(d.values()))["category"] == category]
        trains = [d for d, _ in pairs]
        rows = {
            "network": lambda d, _: num(next(iter(d.values()))["net"]),
            "prior": lambda d, _: chosen(d, ["prior"], 0.0),
        }
        for label, pick in rows.items():
            print(f"  {label:34s} test {summary([pick(d, None) for d in tests])}")
        trains_of = lambda d: [n for n in d if n.startswith("train:")]
        print(f"  {'prior + train instances':34s} test {summary([chosen(d, ['prior'] + trains_of(d), 0.0) for d in tests])}")
        tests_of = lambda d: [n for n in d if n.startswith("test:")]
        print(f"  {'test instances (own model among)':34s} test {summary([chosen(d, tests_of(d), 0.0) for d in tests])}")
        for margin in MARGINS:
            loo = []
            for d in trains:
                first = next(iter(d.values()))
                o = own(index, category, [float(x) for x in first["gt_size"].split(",")])
                loo.append(chosen(d, ["prior"] + [n for n in trains_of(d) if n != o], margin))
            print(f"  margin {margin:<5} train, own left out {summary(loo)}"
                  f"  test {summary([chosen(d, ['prior'] + trains_of(d), margin) for d in tests])}")
        print(f"  {'prior alone':34s} train {summary([chosen(d, ['prior'], 0.0) for d in trains])}")
        if cheap:
            loo = []
            for d, c in pairs:
                o = own(index, category, [float(x) for x in next(iter(d.values()))["gt_size"].split(",")])
                loo.append(chosen(d, ["prior"] + [n for n in trains_of(d) if n != o], 0.0, costs=c))
            print(f"  {'chosen by --choose-by, margin 0':34s} train {summary(loo)}")


if __name__ == "__main__":
    main()
