#!/usr/bin/env bash
# From the repository root of a checkout at the commit that committed this file:
#   bash docs/results/sil-warm-critic/run.sh SEED LR [LR ...]
set -euo pipefail
seed="$1"; shift
here=docs/results/sil-warm-critic
for lr in "$@"; do
  run="$here/runs/lr$lr-seed$seed"
  python -m occmatch_train sil --preset small --iterations 100 --max-env-steps 1000000 \
    --init-policy "$here/start-policy.pt" --critic-lr "$lr" --trajectories 4 --seed "$seed" \
    --snapshot-every 10 --final-eval-episodes 50 --run-dir "$run" --resume --no-progress \
    > "$run.log" 2>&1 || { mkdir -p "$(dirname "$run")"; echo "FAILED lr=$lr" >> "$here/failures.txt"; }
  for snap in "$run"/snapshots/iter_*.pt; do
    out="${snap%.pt}.json"
    [ -f "$out" ] || python -m occmatch_train evaluate "$snap" --episodes 50 --no-perturbed \
      --bootstrap 1000 --output "$out" > /dev/null
  done
done
