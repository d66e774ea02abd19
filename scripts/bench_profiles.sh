#!/usr/bin/env bash
# The binary the first command builds (dev profile) against a full `--release` build, command by
# command, on the same synthetic recordings: convert, annotate (projection and --method model),
# export (shards and LeRobot) and train. Prints one table: the best wall time of RUNS runs of
# each, the CPU time (user + system) of that run, and dev / release.
#
#   bash scripts/bench_profiles.sh [DEV_BIN] [RELEASE_BIN]
#
# DEV_BIN defaults to target/debug/tracekit and RELEASE_BIN to target/release/tracekit (build it
# with `cargo build --release --bin tracekit`: about 45 CPU-minutes on this machine). The two
# binaries run alternately, each first in every other run, so a change of the machine's load
# touches both alike.
# Environment: BENCH_EPISODES (recordings, default 48), BENCH_RUNS (default 4),
# BENCH_TRAIN_STEPS (default 60).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dev="${1:-$root/target/debug/tracekit}"
release="${2:-$root/target/release/tracekit}"
episodes="${BENCH_EPISODES:-48}"
runs="${BENCH_RUNS:-4}"
train_steps="${BENCH_TRAIN_STEPS:-60}"
for b in "$dev" "$release"; do
    if [ ! -x "$b" ]; then
        echo "bench_profiles: no binary $b" >&2
        exit 2
    fi
done
# The model pointer needs ONNX Runtime's library from .venv (scripts/setup.sh).
if [ -z "${ORT_DYLIB_PATH:-}" ]; then
    ORT_DYLIB_PATH="$(ls "$root"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* 2>/dev/null | head -1 || true)"
    export ORT_DYLIB_PATH
fi

work="$(mktemp -d "${TMPDIR:-/tmp}/tracekit-bench-profiles.XXXXXX")"
trap 'rm -rf "$work"' EXIT
"$dev" synth --out "$work/rec" --episodes "$episodes" --tasks 4 --seed 3 --json >/dev/null
frames="$(du -sb "$work/rec" | cut -f1)"
echo "recordings: $episodes episodes, $((frames / 1000000)) MB in $work/rec"

declare -A best_wall best_cpu
# time_it KEY CMD...: runs CMD, keeps the best wall time of KEY and that run's CPU time.
time_it() {
    local key="$1"
    shift
    if ! /usr/bin/time -f '%e %U %S' -o "$work/time" "$@" >/dev/null 2>"$work/err"; then
        echo "bench_profiles: $key failed: $*" >&2
        cat "$work/err" >&2
        exit 1
    fi
    local wall user sys cpu
    read -r wall user sys <"$work/time"
    cpu="$(printf "%.2f" "$(echo "$user + $sys" | bc)")"
    if [ -z "${best_wall[$key]:-}" ] || (($(echo "$wall < ${best_wall[$key]}" | bc))); then
        best_wall[$key]="$wall"
        best_cpu[$key]="$cpu"
    fi
}

commands=(convert "annotate projection" "annotate model" "export shards" "export lerobot" train)
for run in $(seq 1 "$runs"); do
    # Odd runs start with dev, even runs with release: a command that runs right after the
    # other binary's training (caches, the machine's clock) is each binary's turn equally.
    order=(dev release)
    ((run % 2 == 0)) && order=(release dev)
    for profile in "${order[@]}"; do
        bin="$dev"
        [ "$profile" = release ] && bin="$release"
        d="$work/$profile"
        rm -rf "$d"
        mkdir -p "$d"
        time_it "$profile/convert" "$bin" convert "$work/rec" --out "$d/ds" --json
        cp -r "$d/ds" "$d/ds_model"
        time_it "$profile/annotate projection" "$bin" annotate "$d/ds" --json
        time_it "$profile/annotate model" "$bin" annotate "$d/ds_model" --method model --model "$root/models/gripper_pointer.onnx" --json
        "$bin" split "$d/ds" --unseen 1 --val-episodes 1 --json >/dev/null 2>&1
        time_it "$profile/export shards" "$bin" export "$d/ds" --out "$d/shards" --json
        time_it "$profile/export lerobot" "$bin" export "$d/ds" --out "$d/lerobot" --format lerobot --json
        time_it "$profile/train" "$bin" train "$d/shards" --steps "$train_steps" --out "$d/run" --json
        echo "run $run: $profile done"
    done
done

printf '\n| command | dev wall s | release wall s | dev / release | dev CPU s | release CPU s |\n'
printf '|---|---|---|---|---|---|\n'
for c in "${commands[@]}"; do
    dw="${best_wall[dev/$c]}"
    rw="${best_wall[release/$c]}"
    printf '| %s | %s | %s | %.2f | %s | %s |\n' "$c" "$dw" "$rw" "$(echo "$dw / $rw" | bc -l)" \
        "${best_cpu[dev/$c]}" "${best_cpu[release/$c]}"
done
