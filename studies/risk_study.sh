#!/usr/bin/env bash
# docs/results.md, "The variance bound for every agent": MADDPG, RC-MADDPG's control (multiplier
# held at 0) and two RC-MADDPG variants, the same seeds, length and evaluation for all:
#   to-go: --variance-critic to-go --actor-variance state (the actor sees the variance to go)
#   step:  --variance-critic direct --actor-variance step (the demo's: its own next action's variance)
# both with the demo preset's Monte Carlo Lambda_hat(s0) and normalised multiplier.
# Usage: bash studies/risk_study.sh OUT [SEEDS=10] [EPISODES=10000]   (venv on PATH; recorded: runs/study)
# The step reproduction trains the same MADDPG runs again (bit for bit: MADDPG reads no risk
# setting); the recorded run shared them by hard links instead, and its control too.
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/risk_study.sh OUT [SEEDS] [EPISODES]" >&2; exit 2; }
out=$1
seeds=${2:-10}
episodes=${3:-10000}
common=(--preset demo --methods choice --seeds "$seeds" --episodes "$episodes" --eval-start-states 10000
        --eval-rollouts 32)
riskmarl reproduce "${common[@]}" --scenarios 1,1 2,1 --variance-critic to-go --actor-variance state \
  --out "$out/to-go"
riskmarl reproduce "${common[@]}" --scenarios 1,1 --variance-critic direct --actor-variance step \
  --out "$out/step-control"
