#!/usr/bin/env bash
# docs/results.md, "Reward-risk frontiers": (1,1) with the multiplier held fixed for every agent,
# for the two actor terms of studies/risk_study.sh; 3 seeds x 5,000 episodes per point.
# Usage: bash studies/frontiers.sh OUT   (venv on PATH; recorded: runs)
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/frontiers.sh OUT" >&2; exit 2; }
out=$1
common=(--adversaries 1 --good 1 --seeds 3 --episodes 5000 --eval-start-states 4000 --eval-rollouts 32)
riskmarl frontier "${common[@]}" --lambdas 0 10 30 --variance-critic to-go --actor-variance state \
  --out "$out/frontier/1v1"
riskmarl frontier "${common[@]}" --lambdas 10 100 1000 --variance-critic direct --actor-variance step \
  --out "$out/frontier-step/1v1"
# the grid's gap between 10 and 100, and below 10
riskmarl frontier "${common[@]}" --lambdas 3 30 --variance-critic direct --actor-variance step \
  --out "$out/frontier-step/1v1-more"
