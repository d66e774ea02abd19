#!/bin/bash
# Joins the finished shards of a sharded convert into DATASET (docs/scale.md); submit it
# with --dependency=afterok:<the convert array's job id>:
#   sbatch --dependency=afterok:$convert scripts/slurm/merge.sbatch DATASET
#SBATCH --job-name=tk-merge
#SBATCH --cpus-per-task=1
#SBATCH --time=04:00:00
set -euo pipefail
exec "${TRACEKIT:-tracekit}" convert --merge "${1:?usage: merge.sbatch DATASET}"
