#!/usr/bin/env bash
# docs/results.md, "A decay stretched to the run's length": the method of the paper-scale table
# (preset demo) with every step's decay stretched to the run, against its own control (the
# same steps, the multiplier held at 0), at the paper's length and evaluation. The demo's
# decay_updates (1000) was chosen on runs of 2,500 updates; 60,000 episodes are 15,000
# updates, so 6000 keeps the steps' profile over the run.
# MADDPG (and so the deltas) come from the table's run MADDPG_FROM (--maddpg-from), as in
# paper_table.sh.
#   bash studies/decay_study.sh OUT MADDPG_FROM [DECAY_UPDATES=6000] [SEEDS=10] [N,M ...]
# Resumable: rerun the same command after a stop. Recorded: runs/decay-study runs/paper-table/method
# with the defaults and scenario 1,1.
set -euo pipefail
[[ $# -ge 2 ]] || { echo "usage: bash studies/decay_study.sh OUT MADDPG_FROM [DECAY_UPDATES] [SEEDS] [N,M ...]" >&2; exit 2; }
out=$1
maddpg_from=$2
decay=${3:-6000}
seeds=${4:-10}
shift $(($# < 4 ? $# : 4))
if [[ $# -gt 0 ]]; then scenarios=("$@"); else scenarios=(1,1); fi
riskmarl reproduce --preset demo --methods choice --scenarios "${scenarios[@]}" --seeds "$seeds" --seed 0 --episodes 60000 \
  --eval-episodes 1000 --eval-start-states 200 --eval-rollouts 32 --decay-updates "$decay" \
  --maddpg-from "$maddpg_from" --out "$out"
riskmarl report "$out"
