#!/usr/bin/env bash
# docs/results.md, "The variance bound for every agent": the demo's method (the adversaries'
# multipliers started at 30, the good agents' at 0) at 10 seeds x 10,000 episodes on (1,1) and
# (2,1), with MADDPG and the control (the multiplier held at 0), the default evaluation; the
# frontiers of scripts/frontiers.sh and scripts/team_frontiers.sh attached to its table.
# Usage: bash scripts/bound_study.sh [OUT_DIR] [SEEDS] [EPISODES] [N,M ...]   (venv on PATH)
# The recorded runs: the defaults (1,1 and 2,1), and runs/study/start30-1v2 10 10000 1,2.
set -euo pipefail
out=${1:-runs/study/start30}
seeds=${2:-10}
episodes=${3:-10000}
shift $(($# < 3 ? $# : 3))
if [[ $# -gt 0 ]]; then scenarios=("$@"); else scenarios=(1,1 2,1); fi
riskmarl reproduce --preset demo --scenarios "${scenarios[@]}" --seeds "$seeds" --episodes "$episodes" --out "$out"
frontiers=()
for f in runs/frontier-step/1v1 runs/frontier-step/1v1-good \
         runs/frontier-step/1v1-adversaries runs/frontier-step/2v1 runs/frontier-step/2v1-good \
         runs/frontier-step/2v1-adversaries; do
  [[ -f $f/frontier.json ]] && frontiers+=("$f")
done
riskmarl report "$out" --frontier "${frontiers[@]}"
