#!/usr/bin/env bash
# The near-expert start of docs/results/sil-warm-critic with extra SIL options.
# From the repository root of a checkout at the commit that committed this file:
#   bash docs/results/sil-pairing/warm.sh NAME SEED [SIL OPTION ...]
# e.g. bash docs/results/sil-pairing/warm.sh pooled-fixed 0 --cost fixed --expert-pairing pooled
set -euo pipefail
name="$1"; seed="$2"; shift 2
here=docs/results/sil-pairing
run="$here/runs/warm-$name-seed$seed"
mkdir -p "$here/runs"
python -m occmatch_train sil --preset small --iterations 100 --max-env-steps 1000000 \
  --init-policy docs/results/sil-warm-critic/start-policy.pt --trajectories 4 --seed "$seed" \
  --snapshot-every 10 --final-eval-episodes 50 --run-dir "$run" --resume --no-progress "$@" \
  > "$run.log" 2>&1 || echo "FAILED $name seed $seed" >> "$here/failures.txt"
for snap in "$run"/snapshots/iter_*.pt; do
  out="${snap%.pt}.json"
  [ -f "$out" ] || python -m occmatch_train evaluate "$snap" --episodes 50 --no-perturbed \
    --bootstrap 1000 --output "$out" > /dev/null
done
