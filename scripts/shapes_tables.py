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
by its costs and scored with the full fit's errors. `--swing-twist` instead reports the
fit the shipped gains choose at each share of its turn's swing (tilting the y axis) and
twist (about it), "Session 21".
"""
import argparse
import collections
import csv
import json
import math
import pathlib
import statistics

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


def chosen_name(rows, names, margin, costs=None):
    """The shape whose fit the refiner would use: the best shape if its cost (from
    `costs`, default `rows`) undercuts the prior's by `margin`, else the prior; None
    without a fit."""
    costs = costs or rows
    fitted = [n for n in names if not math.isnan(num(costs[n]["cost"])) and not math.isnan(num(rows[n]["err"]))]
    shapes = [n for n in fitted if n != "prior"]
    best = min(shapes, key=lambda n: num(costs[n]["cost"])) if shapes else None
    if "prior" in fitted and (best is None or num(costs[best]["cost"]) >= num(costs["prior"]["cost"]) - margin):
        return "prior"
    return best


def chosen(rows, names, margin, costs=None):
    """The error of the fit the refiner would use ([`chosen_name`]); the network's
    without a fit."""
    name = chosen_name(rows, names, margin, costs)
    return num(rows[name]["err"]) if name else num(next(iter(rows.values()))["net"])


# The probe's grid of (swing, twist) shares, in its column's order.
GRID = [(s, t) for s in (0, 0.5, 0.75, 1) for t in (0, 0.5, 0.75, 1)]


def swing_twist(train, tests, index, category, margin):
    """Each grid point's errors of the fit the refiner uses (shapes with `margin` when
    given, own instance left out on the train bags), train and test."""
    def grid(d, own_left_out):
        first = next(iter(d.values()))
        names = ["prior"]
        if margin is not None:
            o = own(index, category, [float(x) for x in first["gt_size"].split(",")]) if own_left_out else None
            names += [n for n in d if n.startswith("train:") and n != o]
        name = chosen_name(d, names, margin or 0.0)
        if name is None:
            return [num(first["net"])] * len(GRID), None
        row = d[name]
        return [float(x) for x in row["swing_twist"].strip(",").split(",")], (num(row["t_net_cm"]), num(row["t_fit_cm"]))
    return [grid(d, True) for d in train], [grid(d, False) for d in tests]


def centres(pairs):
    """Within 2 cm / mean error truncated at 5 cm, of the network's centre and the fit's."""
    t = [p for p in pairs if p is not None]
    return "  ".join(f"{label} {100 * sum(p[i] < 2 for p in t) / len(t):5.1f} % / {sum(min(p[i], 5) for p in t) / len(t):4.2f} cm"
                     for i, label in ((0, "network"), (1, "fitted centre")))


def summary(errors):
    n = len(errors)
    return (f"{100 * sum(e < 5 for e in errors) / n:5.1f} % / {sum(min(e, 20) for e in errors) / n:5.2f}°"
            f" / {100 * sum(e > 15 for e in errors) / n:4.1f} % over 15°")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", required=True)
    ap.add_argument("--test", nargs="+", required=True)
    ap.add_argument("--choose-by", nargs="+", default=None)
    ap.add_argument("--swing-twist", action="store_true",
                    help="the shares of the swing and the twist (docs/training.md, \"Session 21\") instead")
    args = ap.parse_args()
    index = json.load(open(INDEX))
    train, test = detections(args.train), detections(args.test)
    if args.swing_twist:
        # The shipped choice of fit: the margins of config/models/georef.steps.json.
        steps = json.load(open(INDEX.parent.parent.parent / "models/georef.steps.json"))
        print("within 5° / mean error truncated at 20° / beyond 15°, at shares of the fitted turn's swing and twist")
        for category in CATEGORIES:
            margin = steps.get("align_shapes", {}).get(category)
            of = lambda ds: [d for d in ds if next(iter(d.values()))["category"] == category]
            tr, te = swing_twist(of(train), of(test), index, category, margin)
            print(f"## {category} ({'prior' if margin is None else f'shapes, margin {margin}'})")
            for k, (sw, tw) in enumerate(GRID):
                print(f"  swing {sw:<4} twist {tw:<4}  train {summary([g[k] for g, _ in tr])}  test {summary([g[k] for g, _ in te])}")
            print(f"  translation: train {centres([c for _, c in tr])}; test {centres([c for _, c in te])}")
            # By instance (true size): within 5° with the fit's swing and twist, with the
            # network's swing and the fit's twist, and the prior's mean cost.
            for split, ds, gs in (("train", of(train), tr), ("test", of(test), te)):
                by = collections.defaultdict(list)
                for d, (g, _) in zip(ds, gs):
                    first = next(iter(d.values()))
                    by[first["gt_size"]].append((g, num(d["prior"]["cost"])))
                for size, v in sorted(by.items()):
                    n, k11, k01 = len(v), GRID.index((1, 1)), GRID.index((0, 1))
                    print(f"  {split:5} instance {size}: n {n:3}, within 5° at 1/1 {100 * sum(g[k11] < 5 for g, _ in v) / n:5.1f} %,"
                          f" at 0/1 {100 * sum(g[k01] < 5 for g, _ in v) / n:5.1f} %, prior's mean cost {statistics.fmean(c for _, c in v if not math.isnan(c)):.3f}")
        return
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
