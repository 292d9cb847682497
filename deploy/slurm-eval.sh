#!/usr/bin/env bash
# A sharded evaluation as a Slurm job array: one array task per shard, then one merge.
#
#   sbatch --array=0-3 deploy/slurm-eval.sh --policy hybrid --suite all --episodes-per-task 50
#   # when every task has finished (or chain it: sbatch --dependency=afterok:<jobid> ...):
#   vla-lab merge results/shards/shard-*.json --json results/eval.json
#
# Every array task runs `vla-lab eval ... --shard $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT`
# from the repository root (a shared file system) and writes results/shards/shard-<i>.json.
# VLA_LAB names the binary (default: the release build in $CARGO_TARGET_DIR or ./target).
#SBATCH --job-name=vla-lab-eval
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=02:00:00
#SBATCH --output=results/shards/slurm-%A_%a.log
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?run under sbatch --array=0-(N-1), or set SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT}"
: "${SLURM_ARRAY_TASK_COUNT:?set SLURM_ARRAY_TASK_COUNT (Slurm sets it for an array job)}"
cd "${SLURM_SUBMIT_DIR:-$(dirname "$0")/..}"
bin=${VLA_LAB:-${CARGO_TARGET_DIR:-target}/release/vla-lab}
mkdir -p results/shards
exec "$bin" eval "$@" --threads "${SLURM_CPUS_PER_TASK:-2}" \
  --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" \
  --json "results/shards/shard-$SLURM_ARRAY_TASK_ID.json"
