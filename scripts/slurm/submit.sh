#!/usr/bin/env bash
# Submits the whole sharded pipeline as four SLURM jobs chained with --dependency=afterok
# (docs/scale.md): the convert array, the merge, the annotate array, the annotate merge.
#
#   scripts/slurm/submit.sh SHARDS DATASET CONVERT_ARGS... [-- ANNOTATE_ARGS...]
#   e.g. scripts/slurm/submit.sh 16 /shared/ds /shared/rec --part-size-mb 256 -- --method projection
#
# CONVERT_ARGS are the recordings and convert options (not --out or --shard); ANNOTATE_ARGS
# the annotate options (not --shard). TRACEKIT_SBATCH adds sbatch options to every job (e.g.
# "--partition=cpu --account=lab"); TRACEKIT names the binary (default: tracekit on PATH).
# Prints the job ids: convert=<array> merge=<id> annotate=<array> annotate_merge=<id>.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
usage="usage: $0 SHARDS DATASET CONVERT_ARGS... [-- ANNOTATE_ARGS...]"
shards="${1:?$usage}"
dataset="${2:?$usage}"
shift 2
convert_args=()
while [ $# -gt 0 ] && [ "$1" != -- ]; do
    convert_args+=("$1")
    shift
done
[ "${1:-}" = -- ] && shift
[ "${#convert_args[@]}" -gt 0 ] || { echo "$usage" >&2; exit 2; }
read -r -a extra <<<"${TRACEKIT_SBATCH:-}"
last=$((shards - 1))
# Every task of an array gets the array's size as the shard count.
convert=$(sbatch --parsable "${extra[@]}" --array="0-$last" \
    "$here/convert.sbatch" "${convert_args[@]}" --out "$dataset")
merge=$(sbatch --parsable "${extra[@]}" --dependency="afterok:$convert" \
    "$here/merge.sbatch" "$dataset")
annotate=$(sbatch --parsable "${extra[@]}" --dependency="afterok:$merge" --array="0-$last" \
    "$here/annotate.sbatch" "$dataset" "$@")
annotate_merge=$(sbatch --parsable "${extra[@]}" --dependency="afterok:$annotate" \
    "$here/annotate-merge.sbatch" "$dataset")
echo "convert=$convert merge=$merge annotate=$annotate annotate_merge=$annotate_merge"
