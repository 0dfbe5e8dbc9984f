#!/usr/bin/env bash
# Tuning runs of SIL's reward cost and critic learning rate, from scratch: Hopper-v5,
# 4 expert trajectories, the small preset (3M steps), tuning seeds only.
# From the repository root of a checkout at the commit that committed this file:
#   bash docs/results/sil-reward-cost/run.sh COST LR SEED [SEED ...]
# COST: transported (the paper's) or potential; LR: the critic's learning rate.
set -euo pipefail
cost="$1"; lr="$2"; shift 2
here=docs/results/sil-reward-cost
mkdir -p "$here/runs"
for seed in "$@"; do
  run="$here/runs/$cost-lr$lr-traj4-seed$seed"
  python -m occmatch_train sil --preset small --trajectories 4 --seed "$seed" \
    --reward-cost "$cost" --critic-lr "$lr" --snapshot-every 30 \
    --run-dir "$run" --resume --no-progress >> "$run.log" 2>&1 \
    || echo "FAILED $cost lr=$lr seed=$seed" >> "$here/failures.txt"
done
