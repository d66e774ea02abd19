#!/usr/bin/env bash
# The robosuite benchmark, end to end, timed stage by stage (docs/sim.md reports its figures):
#   record (scripts/sim/record.py: robosuite's collection, robomimic's observation rendering),
#   convert, annotate --method projection, the projection check against robosuite's own
#   projection and segmentation mask, split (the cereal task held out), export, the five
#   variants trained and evaluated in closed loop in robosuite, and the rig pointer trained on
#   a few of the rendered episodes and evaluated on the others.
#
#   bash scripts/sim/benchmark.sh [OUT] [DEMOS] [ROLLOUTS] [STEPS]
#
# Defaults: OUT=/tmp/tracekit-sim, 10 demonstrations per task, 10 rollouts per row and split,
# 1200 training steps. RECORDINGS=DIR reuses a record.py output instead of recording. Needs
# `bash scripts/setup.sh --sim` (.venv-sim) and the built binary. The trainer runs with one
# candle thread (CANDLE_NUM_THREADS=1): its pool spin-waits, which starves the simulator
# process it alternates with on 2 cores.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out="${1:-/tmp/tracekit-sim}"
demos="${2:-10}"
rollouts="${3:-10}"
steps="${4:-1200}"
tk="${TRACEKIT:-$root/target/debug/tracekit}"
sim_py="$root/.venv-sim/bin/python"
py="$root/.venv/bin/python"
[ -x "$sim_py" ] || { echo "benchmark: $sim_py is missing (bash scripts/setup.sh --sim)" >&2; exit 1; }
[ -x "$tk" ] || { echo "benchmark: $tk is missing (cargo build --bin tracekit)" >&2; exit 1; }
rm -rf "$out"
mkdir -p "$out"
export CANDLE_NUM_THREADS="${CANDLE_NUM_THREADS:-1}"
started=$(date +%s)
stage() {
    local name="$1"
    shift
    local t0=$EPOCHREALTIME
    "$@"
    awk -v n="$name" -v a="$t0" -v b="$EPOCHREALTIME" 'BEGIN { printf "benchmark: %-10s %7.1f s\n", n, b - a }' | tee -a "$out/times.txt"
}
if [ -n "${RECORDINGS:-}" ]; then
    ln -s "$(cd "$RECORDINGS" && pwd)" "$out/rec"
else
    stage record "$sim_py" "$root/scripts/sim/record.py" --out "$out/rec" --demos "$demos" --size 128 --seed 0 --mask-demos 2
fi
stage convert "$tk" convert "$out/rec" --out "$out/dataset"
stage annotate "$tk" annotate "$out/dataset" --method projection
stage check "$py" "$root/scripts/sim/check_projection.py" "$out/rec" "$out/dataset" | tee "$out/projection.json"
stage split "$tk" split "$out/dataset" --unseen-tasks "put the cereal in its bin" --val-episodes 1 --seed 0
stage export "$tk" export "$out/dataset" --out "$out/shards"
stage train "$tk" train "$out/shards" --variant all --steps "$steps" --closed-loop "$out/rec" \
    --rollouts "$rollouts" --out "$out/runs"
# The rig pointer on the real Panda gripper: trained on the first episode of each task (labels:
# the projection's points), evaluated on all the others, beside the bundled detector (drawn for
# the synthetic magenta gripper).
read -r train_eps eval_eps < <("$py" - "$out/dataset/episodes.parquet" <<'PY'
import sys
import pyarrow.parquet as pq
rows = pq.read_table(sys.argv[1], columns=["episode_index", "task_index"]).to_pylist()
first = {}
for r in rows:
    first.setdefault(r["task_index"], r["episode_index"])
train = sorted(first.values())
rest = [r["episode_index"] for r in rows if r["episode_index"] not in train]
print(",".join(map(str, train)), ",".join(map(str, rest)))
PY
)
stage pointer "$tk" pointer train "$out/dataset" --out "$out/rig_pointer.onnx" --episodes "$train_eps" --size 128
stage eval "$tk" pointer eval "$out/dataset" --model "$out/rig_pointer.onnx" --episodes "$eval_eps"
stage bundled "$tk" pointer eval "$out/dataset" --model "$root/models/gripper_pointer.onnx" --episodes "$eval_eps"
printf 'benchmark: whole run %d s\n' "$(( $(date +%s) - started ))" | tee -a "$out/times.txt"
