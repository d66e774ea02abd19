#!/bin/bash
# One shard of a sharded annotate per array task (docs/scale.md, docs/annotate.md):
#   sbatch --array=0-15 scripts/slurm/annotate.sbatch DATASET [annotate options]
# TRACEKIT_SHARDS overrides the shard count (for resubmitting single tasks).
#SBATCH --job-name=tk-annotate
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --requeue
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?submit as a job array: sbatch --array=0-N}"
shards="${TRACEKIT_SHARDS:-$SLURM_ARRAY_TASK_COUNT}"
dataset="${1:?usage: annotate.sbatch DATASET [annotate options]}"
shift
exec "${TRACEKIT:-tracekit}" annotate "$dataset" "$@" --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --shard "$SLURM_ARRAY_TASK_ID/$shards"
