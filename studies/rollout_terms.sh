#!/usr/bin/env bash
# docs/results.md, "The constraint steered by its own Monte Carlo estimate": the demo's method
# (the choice term) with MADDPG and its control, then the same method with the rollout actor
# terms (--actor-variance pathwise, likelihood; TERMS=entropy at f68d7a2) in its place,
# against the same MADDPG runs and deltas, the multipliers started at LAMBDA_INIT (default
# "3 0": the choice term's 30 for the adversaries over the ~10x larger whole-return variance
# the rollout terms penalise).
# TERMS="pathwise" runs only those terms; BUDGET="64 8" gives them 64 start states x 8 rollouts
# per update (default 16 x 8), into OUT/TERM-64x8. OPTIONS="--NAME VALUE ..." adds reproduce's
# training options to those runs, into OUT/TERM-SUFFIX with SUFFIX given.
# Usage: bash studies/rollout_terms.sh OUT [SEEDS=3] [EPISODES=10000] [N,M ...]   (venv on PATH)
# Resumable: rerun the same command. Then `riskmarl compare OUT/*/1v1/rc-maddpg-*`.
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/rollout_terms.sh OUT [SEEDS] [EPISODES] [N,M ...]" >&2; exit 2; }
out=$1
seeds=${2:-3}
episodes=${3:-10000}
shift $(($# < 3 ? $# : 3))
if [[ $# -gt 0 ]]; then scenarios=("$@"); else scenarios=(1,1); fi
lambda_init=(${LAMBDA_INIT:-3 0})
scale=(--scenarios "${scenarios[@]}" --seeds "$seeds" --episodes "$episodes")
riskmarl reproduce --preset demo --methods choice "${scale[@]}" --out "$out/choice"
budget=(${BUDGET:-})
for term in ${TERMS:-pathwise likelihood}; do
  riskmarl reproduce --preset demo --methods choice "${scale[@]}" --actor-variance "$term" \
    --lambda-init "${lambda_init[@]}" \
    ${BUDGET:+--term-states "${budget[0]}" --term-rollouts "${budget[1]}"} ${OPTIONS:-} \
    --no-control --maddpg-from "$out/choice" --out "$out/$term${BUDGET:+-${budget[0]}x${budget[1]}}${SUFFIX:+-$SUFFIX}"
done
