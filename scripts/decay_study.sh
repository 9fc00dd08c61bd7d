#!/usr/bin/env bash
# docs/results.md, "A decay stretched to the run's length": the method of the paper-scale table
# (preset demo) with every step's decay stretched to the run, against its own control (the
# same steps, the multiplier held at 0), at the paper's length and evaluation. The demo's
# decay_updates (1000) was chosen on runs of 2,500 updates; 60,000 episodes are 15,000
# updates, so 6000 keeps the steps' profile over the run.
# MADDPG (and so the deltas) come from the table's run (--maddpg-from), as in paper_table.sh.
#   bash scripts/decay_study.sh [OUT=runs/decay-study] [DECAY_UPDATES=6000] [SEEDS=10] [N,M ...]
# Resumable: rerun the same command after a stop. Recorded: the defaults with scenario 1,1,
# MADDPG from runs/paper-table/method.
set -euo pipefail
out=${1:-runs/decay-study}
decay=${2:-6000}
seeds=${3:-10}
shift $(($# < 3 ? $# : 3))
if [[ $# -gt 0 ]]; then scenarios=("$@"); else scenarios=(1,1); fi
riskmarl reproduce --preset demo --scenarios "${scenarios[@]}" --seeds "$seeds" --seed 0 --episodes 60000 \
  --eval-episodes 1000 --eval-start-states 200 --eval-rollouts 32 --decay-updates "$decay" \
  --maddpg-from "${MADDPG_FROM:-runs/paper-table/method}" --out "$out"
riskmarl report "$out"
