#!/usr/bin/env bash
# Table 1 at the paper's scale: scenarios 1,1 1,2 2,1 2,2, 60,000 training episodes per seed,
# evaluation 1000 episodes and vor over S=200 start states x K=32 rollouts, into
#   OUT/method   MADDPG, the choice method (--methods choice, the demo's before noise) and its control;
#   OUT/literal  the paper's mechanism as written (preset paper, target mode), against the same
#                MADDPG runs (--maddpg-from OUT/method), so the same deltas;
# then one Table 1 of both: riskmarl report OUT.
#   bash studies/paper_table.sh OUT [SEEDS=10] [FIRST_SEED=0]
# MADDPG_FROM=DIR takes MADDPG from an earlier reproduction at this scale. DELTA_FROM=OUT0 adds
# seeds to an earlier OUT0 of this script: its deltas (--delta-from), so that `riskmarl pool`
# joins the seeds, e.g. seeds 10-29 after 0-9:
#   DELTA_FROM=runs/paper-table bash studies/paper_table.sh runs/paper-table-10-29 20 10
#   riskmarl pool results/paper runs/paper-table/method runs/paper-table/literal \
#     runs/paper-table-10-29/method runs/paper-table-10-29/literal
# Resumable: rerun the same command after a stop; in a fresh checkout, first copy the kept results
# to OUT (`mkdir -p runs && cp -r results/paper runs/paper-table`): they count as finished work
# (docs/usage.md). The recorded run (docs/results.md): OUT=runs/paper-table 10 0 with
# MADDPG_FROM=runs/paper (riskmarl reproduce --preset paper --seeds 10 --eval-start-states 200
# --eval-rollouts 32 --out runs/paper, stopped after its MADDPG stages), then seeds 10-29 as above,
# kept in results/paper/method-10-29 and literal-10-29.
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/paper_table.sh OUT [SEEDS] [FIRST_SEED]" >&2; exit 2; }
out=$1
seeds=${2:-10}
first=${3:-0}
scale=(--scenarios 1,1 1,2 2,1 2,2 --seeds "$seeds" --seed "$first" --episodes 60000
       --eval-episodes 1000 --eval-start-states 200 --eval-rollouts 32)
riskmarl reproduce --preset demo --methods choice "${scale[@]}" ${MADDPG_FROM:+--maddpg-from "$MADDPG_FROM"} \
  ${DELTA_FROM:+--delta-from "$DELTA_FROM/method"} --out "$out/method"
riskmarl reproduce --preset paper --constraint target --no-control "${scale[@]}" --maddpg-from "$out/method" \
  ${DELTA_FROM:+--delta-from "$DELTA_FROM/literal"} --out "$out/literal"
riskmarl report "$out"
