#!/bin/bash
# A onepix sweep split across a Slurm job array: task i of n runs shard i/n into its own
# directory; a dependent job merges the shards into exactly the single-machine result
# (every point's seeds derive from the sweep's seed and the point's value, not from the shard).
#
#   sbatch --array=0-15 deploy/slurm/sweep.sbatch
#   # then, once the array is done (or: sbatch --dependency=afterok:JOBID --wrap "…merge…"):
#   onepix sweep merge "$SWEEP_DIR"/shard-* --out "$SWEEP_DIR"/merged
#
# Change SWEEP_ARGS for another sweep; every shard must run the same arguments.
#SBATCH --job-name=onepix-sweep
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=01:00:00
#SBATCH --output=onepix-sweep-%A_%a.log

set -euo pipefail

ONEPIX=${ONEPIX:-onepix}
SWEEP_DIR=${SWEEP_DIR:-$PWD/sweep-${SLURM_ARRAY_JOB_ID:-local}}
SWEEP_ARGS=${SWEEP_ARGS:-"power --detector det36a --from 1e-9 --to 1e-4 --log --steps 64 --repeats 20 --size 64"}
TASK=${SLURM_ARRAY_TASK_ID:-0}
# The array's size is the shard count: --array=0-15 gives 16 shards.
COUNT=${SLURM_ARRAY_TASK_COUNT:-1}

mkdir -p "$SWEEP_DIR"
# shellcheck disable=SC2086  # SWEEP_ARGS is a word list on purpose
"$ONEPIX" sweep $SWEEP_ARGS --shard "$TASK/$COUNT" --out "$SWEEP_DIR/shard-$TASK"
