#!/usr/bin/env bash
# The comparison across three environments: fair.toml's Hopper-v5 trials with 4
# trajectories beside three-envs.toml's HalfCheetah-v5 and Walker2d-v5 trials, linked
# into one runs/ (relative links) for one report:
#
#   bash docs/reproduction/three-envs-all/link.sh
#   python -m occmatch_train report docs/reproduction/three-envs-all --no-evaluate
set -euo pipefail
cd "$(dirname "$0")"
mkdir -p runs
for d in ../fair/runs/*-Hopper-v5-traj4-seed*/ ../three-envs/runs/*/; do
    name="$(basename "$d")"
    ln -sfn "../${d%/}" "runs/$name"
done
ls runs | wc -l
