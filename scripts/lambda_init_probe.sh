#!/usr/bin/env bash
# docs/results.md, "Reward-risk frontiers": the learned (normalised) multiplier started at lambda = 30,
# where the (1,1) frontier reaches the good agent's bound, instead of at 0; the frontier's seeds,
# length, deltas (runs/frontier/1v1/1v1/delta.json) and evaluation.
# Usage: bash scripts/lambda_init_probe.sh [OUT_DIR]   (venv on PATH)
set -euo pipefail
out=${1:-runs/lambda_init_30}
riskmarl train --algo rc-maddpg --constraint actor --actor-variance step --variance-critic direct \
  --variance-estimate rollout --multiplier normalised --lr-lambda 0.1 --variance-ema 0.05 --lambda-init 30 \
  --delta 0.046036913560857075 0.004255283847040922 --seeds 3 --episodes 5000 --chunk-episodes 200 --out "$out"
riskmarl evaluate "$out" --start-states 4000 --rollouts 32 --seed 12345
