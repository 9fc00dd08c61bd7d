#!/usr/bin/env bash
# The 1v1 study of docs/results.md, "Constraint study": MADDPG, then RC-MADDPG's actor
# variance terms at a fixed multiplier and with the normalised multiplier. Each run is
# 2 seeds x 4,000 episodes; about 25 minutes in all on the 2-core development machine.
#   bash studies/constraint_study.sh OUT     (recorded: runs/constraint_study)
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/constraint_study.sh OUT" >&2; exit 2; }
out=$1
mkdir -p "$out"
common=(--episodes 4000 --seeds 2)
rc=(--algo rc-maddpg --constraint actor --variance-critic direct --variance-estimate rollout)
fixed=(--lambda-init 10 --lr-lambda 1e-12)
delta=(--delta 0.059 0.0045)  # half of MADDPG's vor at this length (adversary, good agent)

run() {  # NAME ARGS...: train unless done, then evaluate unless done
  local name=$1; shift
  [ -f "$out/$name/eval.json" ] && return
  [ -d "$out/$name" ] && resume=(--resume) || resume=()
  riskmarl train "$@" "${common[@]}" --out "$out/$name" "${resume[@]}"
  riskmarl evaluate "$out/$name" --episodes 200 --continuing-steps 25
}

run maddpg --algo maddpg
run state_lambda10 "${rc[@]}" --actor-variance state "${fixed[@]}" "${delta[@]}"
run step_lambda10 "${rc[@]}" --actor-variance step "${fixed[@]}" "${delta[@]}"
run step_normalised_0.05 "${rc[@]}" --actor-variance step --multiplier normalised --lr-lambda 0.05 "${delta[@]}"
run step_normalised_0.1 "${rc[@]}" --actor-variance step --multiplier normalised --lr-lambda 0.1 "${delta[@]}"
riskmarl compare "$out"/*/
