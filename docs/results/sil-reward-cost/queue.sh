#!/usr/bin/env bash
# From the repository root of a checkout at the commit of run.sh: runs the tuning runs one after another

cd "$(dirname "$0")/../../.."
bash docs/results/sil-reward-cost/run.sh potential 2e-4 0 1
bash docs/results/sil-reward-cost/run.sh transported 2e-4 0 1
bash docs/results/sil-reward-cost/run.sh potential 5e-4 0 1
bash docs/results/sil-reward-cost/run.sh potential 1e-4 0 1
