#!/usr/bin/env bash
# The last-10% check of the SIL target (learned SIL, Hopper-v5, 4 trajectories, seeds
# 100-102): the fair sweep's three trials rerun with their exact commands plus
# --snapshot-every 30, then the policy at iteration 179 (90% of the 200 iterations) scored
# as the final one was, against the held-out pool. Same seed, one thread: the rerun
# follows the sweep trial's path, which its final evaluation shows.
# From the repository root of a clean checkout at the sweep's SIL commit (7d919fc):
#   bash PATH/TO/run.sh
set -euo pipefail
here=docs/reproduction/last-tenth
mkdir -p "$here/runs"
for seed in 100 101 102; do
  run="$here/runs/sil-Hopper-v5-traj4-seed$seed"
  python -m occmatch_train sil --preset small --cost learned --env-id Hopper-v5 \
    --trajectories 4 --seed "$seed" --snapshot-every 30 --run-dir "$run" --resume \
    --no-progress >> "$run.log" 2>&1 || { echo "FAILED training seed=$seed" >> "$here/failures.txt"; continue; }
  python -m occmatch_train evaluate "$run/snapshots/iter_00179.pt" \
    --output "$run/snapshots/iter_00179.json" >> "$run.log" 2>&1 \
    || echo "FAILED snapshot evaluation seed=$seed" >> "$here/failures.txt"
done
