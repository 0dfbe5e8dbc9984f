#!/usr/bin/env bash
# The main job (README's first command, `python -m occmatch_train sil`, every setting at
# its default) on seeds not used to choose its budget, one after another, each run's wall
# time from start to exit in times.tsv. From the repository root of a checkout at the
# commit that committed this file:
#   bash docs/results/main-job/run.sh SEED [SEED ...]
set -euo pipefail
here=docs/results/main-job
mkdir -p "$here/runs"
for seed in "$@"; do
  run="$here/runs/seed$seed"
  start=$(date +%s.%N)
  status=0
  python -m occmatch_train sil --seed "$seed" --run-dir "$run" > "$run.log" 2>&1 || status=$?
  end=$(date +%s.%N)
  printf '%s\t%.1f\t%s\n' "$seed" "$(echo "$end - $start" | bc)" "$status" >> "$here/times.tsv"
done
