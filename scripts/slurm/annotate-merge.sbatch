#!/bin/bash
# Joins the shards of a sharded annotate (docs/scale.md); submit it with
# --dependency=afterok:<the annotate array's job id>.
#SBATCH --job-name=tk-annotate-merge
#SBATCH --cpus-per-task=1
#SBATCH --time=01:00:00
set -euo pipefail
exec "${TRACEKIT:-tracekit}" annotate "${1:?usage: annotate-merge.sbatch DATASET}" --merge
