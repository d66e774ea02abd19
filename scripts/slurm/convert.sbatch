#!/bin/bash
# One shard of a sharded convert per array task (docs/scale.md):
#   sbatch --array=0-15 scripts/slurm/convert.sbatch RECORDINGS... --out DATASET [convert options]
# Shard I of N: I is the array task, N the array's size (TRACEKIT_SHARDS overrides it, for
# resubmitting single tasks: TRACEKIT_SHARDS=16 sbatch --array=5 ...). A task that is run
# again resumes its shard. The tracekit binary: $TRACEKIT, else tracekit on PATH.
#SBATCH --job-name=tk-convert
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --requeue
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?submit as a job array: sbatch --array=0-N}"
shards="${TRACEKIT_SHARDS:-$SLURM_ARRAY_TASK_COUNT}"
exec "${TRACEKIT:-tracekit}" convert "$@" --jobs "${SLURM_CPUS_PER_TASK:-1}" \
    --shard "$SLURM_ARRAY_TASK_ID/$shards"
