#!/usr/bin/env bash
# docs/results.md, "Reward-risk frontiers": the multiplier held for one team at a time (the
# other's at 0), and the (2,1) frontier held for every agent; the `step` actor term, 3 seeds x
# 5,000 episodes per point, as studies/frontiers.sh.
# Usage: bash studies/team_frontiers.sh OUT   (venv on PATH; recorded: runs)
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/team_frontiers.sh OUT" >&2; exit 2; }
out=$1
common=(--seeds 3 --episodes 5000 --eval-start-states 4000 --eval-rollouts 32
        --variance-critic direct --actor-variance step)
riskmarl frontier "${common[@]}" --adversaries 2 --good 1 --lambdas 3 10 30 100 --out "$out/frontier-step/2v1"
for team in good adversaries; do
  riskmarl frontier "${common[@]}" --adversaries 1 --good 1 --lambdas 10 30 100 --held-for "$team" \
    --out "$out/frontier-step/1v1-$team"
done
for team in good adversaries; do
  riskmarl frontier "${common[@]}" --adversaries 2 --good 1 --lambdas 10 30 100 --held-for "$team" \
    --out "$out/frontier-step/2v1-$team"
done
