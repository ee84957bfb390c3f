#!/usr/bin/env bash
# The figures of docs/speed.md in one run: `georef bench` for paper and compact, batch 1
# and 8, 1 and 4 iterations, in every kernel mode this CPU has, alternated ROUNDS times
# with RELEASE_CMD, a command that times the release's PyTorch network (paper, 4
# iterations, batch 1; see docs/speed.md), when it is set. Run it on an otherwise idle
# machine. Output: a log per round under OUT (default target/speed_run).
#
#   RELEASE_CMD='python3 /path/to/release_timing.py' scripts/speed_run.sh
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-target/speed_run}
rounds=${ROUNDS:-2}
samples=${SAMPLES:-25}
mkdir -p "$out"
cargo build --release --locked --bin georef
bin=target/release/georef
grep -m1 'model name' /proc/cpuinfo | tee "$out/machine.txt"
for round in $(seq 1 "$rounds"); do
    echo "== round $round: georef bench"
    "$bin" bench --preset paper --preset compact --iterations 1,4 --batch 1,8 --cpu all --samples "$samples" | tee "$out/georef_round$round.txt"
    if [ -n "${RELEASE_CMD:-}" ]; then
        echo "== round $round: the release's PyTorch network: $RELEASE_CMD"
        bash -c "$RELEASE_CMD" | tee "$out/release_round$round.txt"
    else
        echo "== round $round: RELEASE_CMD not set, the release's figure is skipped"
    fi
done
