#!/usr/bin/env bash
# docs/results.md, "Reward-risk frontiers": the learned (normalised) multiplier started where a
# frontier meets a bound instead of at 0: one value for every agent (default 30, where the (1,1)
# frontier held for every agent reaches the good agent's bound) or one per agent, adversaries
# first; the frontier's seeds, length, deltas (runs/frontier/1v1/1v1/delta.json) and evaluation.
# Usage: bash studies/lambda_init_probe.sh OUT [LAMBDA ...]   (venv on PATH; recorded: runs/lambda_init_30)
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/lambda_init_probe.sh OUT [LAMBDA ...]" >&2; exit 2; }
out=$1
shift
lambdas=("${@:-30}")
riskmarl train --algo rc-maddpg --constraint actor --actor-variance step --variance-critic direct \
  --variance-estimate rollout --multiplier normalised --lr-lambda 0.1 --variance-ema 0.05 \
  --lambda-init "${lambdas[@]}" \
  --delta 0.046036913560857075 0.004255283847040922 --seeds 3 --episodes 5000 --chunk-episodes 200 --out "$out"
riskmarl evaluate "$out" --start-states 4000 --rollouts 32 --seed 12345
