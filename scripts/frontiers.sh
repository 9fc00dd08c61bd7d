#!/usr/bin/env bash
# docs/results.md, "Reward-risk frontiers": (1,1) with the multiplier held fixed for every agent,
# for the two actor terms of scripts/risk_study.sh; 3 seeds x 5,000 episodes per point.
# Usage: bash scripts/frontiers.sh [OUT_DIR]   (venv on PATH)
set -euo pipefail
out=${1:-runs}
common=(--adversaries 1 --good 1 --seeds 3 --episodes 5000 --eval-start-states 4000 --eval-rollouts 32)
riskmarl frontier "${common[@]}" --lambdas 0 10 30 --variance-critic to-go --actor-variance state \
  --out "$out/frontier/1v1"
riskmarl frontier "${common[@]}" --lambdas 10 100 1000 --variance-critic direct --actor-variance step \
  --out "$out/frontier-step/1v1"
# the grid's gap between 10 and 100, and below 10
riskmarl frontier "${common[@]}" --lambdas 3 30 --variance-critic direct --actor-variance step \
  --out "$out/frontier-step/1v1-more"
