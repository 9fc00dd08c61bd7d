#!/usr/bin/env bash
# docs/results.md, "The variance bound for every agent": MADDPG, RC-MADDPG's control (multiplier
# held at 0) and two RC-MADDPG variants on (1,1) and (2,1), the same seeds and length for all:
#   to-go: --variance-critic to-go --actor-variance state (the actor sees the variance to go)
#   step:  the demo's earlier variant (--actor-variance step: its own next action's variance)
# both with the Monte Carlo Lambda_hat(s0) and the normalised multiplier of the demo preset.
# Usage: bash scripts/risk_study.sh [OUT_DIR] [SEEDS] [EPISODES]   (venv on PATH)
set -euo pipefail
out=${1:-runs/study}
seeds=${2:-10}
episodes=${3:-10000}
common=(--preset demo --scenarios 1,1 2,1 --seeds "$seeds" --episodes "$episodes" --eval-start-states 10000)
riskmarl reproduce "${common[@]}" --variance-critic to-go --actor-variance state --out "$out/to-go"
# the same MADDPG runs again (bit for bit: the risk settings do not enter MADDPG), then the step variant
riskmarl reproduce "${common[@]}" --variance-critic direct --actor-variance step --no-control --out "$out/step"
