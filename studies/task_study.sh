#!/usr/bin/env bash
# The risk tables of the other tasks (docs/results.md, "Physical Deception and Predator-Prey"):
# MADDPG, RC-MADDPG with the variance bound (the demo's method) and RC-MADDPG with the CVaR
# bound, on one scenario of one task, the same seeds, evaluated from the same start states.
#   bash studies/task_study.sh OUT TASK N,M [SEEDS=5] [EPISODES=10000]
#   bash studies/task_study.sh runs/tasks/physical-deception physical-deception 1,2
#   bash studies/task_study.sh runs/tasks/predator-prey predator-prey 3,1
# The bounds: delta_i = half of MADDPG's vor_i (the protocol's), and for the CVaR
# delta_i = (MADDPG's mean discounted return_i + its cvar_total_i) / 2: half the way from its
# CVaR up to its mean. The CVaR's multiplier is held in [0, 1]: its penalty is lambda / alpha per
# unit of shortfall (10x the return at lambda = 1), and at the variance's lambda_max = 100 the
# penalised critic's targets reach 1e4 and training falls apart (docs/results.md).
# METHOD=noise runs both bounds with that method instead (--methods noise; --risk cvar --method
# noise), MADDPG copied from OUT_FROM=DIR (an OUT of this script) when given.
# Rerun the same command after a stop: every step resumes or is skipped.
# Needs the venv on PATH (`source .venv/bin/activate`).
set -euo pipefail
if [[ $# -lt 3 ]]; then echo "usage: bash studies/task_study.sh OUT TASK N,M [SEEDS] [EPISODES]" >&2; exit 2; fi
out=$1; task=$2; scenario=$3; seeds=${4:-5}; episodes=${5:-10000}
n=${scenario%,*}; m=${scenario#*,}

riskmarl reproduce --preset demo --task "$task" --scenarios "$scenario" --seeds "$seeds" --episodes "$episodes" \
  --no-control ${METHOD:+--methods "$METHOD"} ${OUT_FROM:+--maddpg-from "$OUT_FROM/vor"} --out "$out/vor"

maddpg="$out/vor/${n}v${m}/maddpg"
delta=$(python - "$maddpg" <<'PY'
import sys
from riskmarl.experiments.eval_stats import empirical_cvar
from riskmarl.experiments.layout import read_eval
summary, raw = read_eval(sys.argv[1])
ret = raw["returns_discounted"].astype(float)  # (seeds, episodes, agents)
alpha = summary["settings"]["cvar_alpha"]
delta = 0.5 * (ret.mean(axis=(0, 1)) + empirical_cvar(ret, alpha, axis=1).mean(axis=0))
print(" ".join(f"{d:.4f}" for d in delta))
PY
)
echo "CVaR bounds: $delta"
cvar="$out/cvar"
if [ -n "${METHOD:-}" ]; then method=(--method "$METHOD")
else method=(--multiplier normalised --lr-lambda 0.01 --lambda-max 1 --variance-ema 0.05); fi
args=(--algo rc-maddpg --risk cvar --delta $delta --task "$task" --adversaries "$n" --good "$m" --seeds "$seeds"
      --episodes "$episodes" "${method[@]}" --chunk-episodes 200 --out "$cvar")
if [ -f "$cvar/params.npz" ]; then :
elif [ -d "$cvar" ]; then riskmarl train "${args[@]}" --resume
else riskmarl train "${args[@]}"; fi
[ -f "$cvar/eval.json" ] || riskmarl evaluate "$cvar"
riskmarl compare "$out/vor" "$cvar"
