#!/bin/bash
# Converts one shard and annotates it in the same array task (docs/scale.md): the shard's
# recordings are read once, its images annotated while on the node, and the merge carries
# every shard's annotations into the merged dataset (per-episode methods only: a camera fit
# fits the whole dataset, so run it on the merged dataset instead).
#   sbatch --array=0-15 scripts/slurm/convert-annotate.sbatch DATASET RECORDINGS... [convert options] [-- annotate options]
#   sbatch --dependency=afterok:<array job id> scripts/slurm/merge.sbatch DATASET
# TRACEKIT_SHARDS overrides the shard count (for resubmitting single tasks).
#SBATCH --job-name=tk-convert-annotate
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --requeue
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?submit as a job array: sbatch --array=0-N}"
tk="${TRACEKIT:-tracekit}"
shards="${TRACEKIT_SHARDS:-$SLURM_ARRAY_TASK_COUNT}"
threads="${SLURM_CPUS_PER_TASK:-1}"
dataset="${1:?usage: convert-annotate.sbatch DATASET RECORDINGS... [-- annotate options]}"
shift
convert_args=()
while [ $# -gt 0 ] && [ "$1" != -- ]; do
    convert_args+=("$1")
    shift
done
[ "${1:-}" = -- ] && shift
"$tk" convert "${convert_args[@]}" --out "$dataset" --jobs "$threads" \
    --shard "$SLURM_ARRAY_TASK_ID/$shards"
shard_dir="$dataset/shards/$(printf 'convert-%05d-of-%05d' "$SLURM_ARRAY_TASK_ID" "$shards")"
# A shard whose recordings all failed or were left out has no dataset to annotate.
if [ -f "$shard_dir/dataset.json" ]; then
    "$tk" annotate "$shard_dir" "$@" --threads "$threads"
fi
