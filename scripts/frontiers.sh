#!/usr/bin/env bash
# docs/results.md, "Reward-risk frontiers": the (1,1) and (2,1) frontiers of the method the demo
# uses (--variance-critic to-go --actor-variance state), each agent's multiplier held at each lambda.
# Usage: bash scripts/frontiers.sh [OUT_DIR] [SEEDS] [EPISODES]   (venv on PATH)
set -euo pipefail
out=${1:-runs/frontier}
seeds=${2:-3}
episodes=${3:-5000}
for scn in "1 1" "2 1"; do
  set -- $scn
  riskmarl frontier --adversaries "$1" --good "$2" --lambdas 0 10 30 100 300 1000 --seeds "$seeds" \
    --episodes "$episodes" --variance-critic to-go --actor-variance state --eval-start-states 4000 \
    --out "$out/${1}v${2}"
done
