#!/usr/bin/env bash
# The Gaussian head's variance under a held multiplier (docs/results.md, "Continuous actions"):
# 1v1 Keep-Away, mpe2 dynamics, --action-head gaussian; RC-MADDPG with the `step` term and the
# multiplier held at each lambda (0 = the control), the same seeds, evaluated from the same
# start states. Rerun after a stop: finished runs are skipped.
#   bash studies/gaussian_study.sh OUT [SEEDS=3] [EPISODES=4000] [LAMBDA ...]   (default lambdas 0 30 100)
#   MODE=target bash studies/gaussian_study.sh runs/gaussian-target 3 4000 0 30 300
# MODE=target penalises the actor's critic target instead (--constraint target, direct critic).
# STD=learned gives the head a learned std (--gaussian-std learned):
#   STD=learned bash studies/gaussian_study.sh runs/gaussian-learned 3 4000 0 30 100
# Needs the venv on PATH (`source .venv/bin/activate`).
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/gaussian_study.sh OUT [SEEDS] [EPISODES] [LAMBDA ...]" >&2; exit 2; }
out=$1; seeds=${2:-3}; episodes=${3:-4000}
shift $(( $# < 3 ? $# : 3 ))
lambdas=("${@:-0 30 100}"); lambdas=(${lambdas[@]})
if [ "${MODE:-step}" = target ]; then term=(--constraint target); else term=(--constraint actor --actor-variance step); fi
for lam in "${lambdas[@]}"; do
  run="$out/lambda$lam"
  if [ ! -f "$run/params.npz" ]; then
    rm -rf "$run"
    riskmarl train --algo rc-maddpg --action-head gaussian --gaussian-std "${STD:-fixed}" --dynamics mpe2 "${term[@]}" \
      --variance-critic direct --multiplier fixed --lambda-init "$lam" \
      --lambda-max "$(( lam > 100 ? lam : 100 ))" --delta 0 --seeds "$seeds" --episodes "$episodes" --out "$run"
  fi
  [ -f "$run/eval.json" ] || riskmarl evaluate "$run"
done
python - "$out" <<'PY'
import json, pathlib, sys
from riskmarl.experiments.tables import agent_ci, ci_text, md_table
rows = []
for run in sorted(pathlib.Path(sys.argv[1]).glob("lambda*"), key=lambda p: float(p.name[6:])):
    s = json.loads((run / "eval.json").read_text())
    rows.append([run.name[6:]] + [ci_text(agent_ci(s, m, i), d) for i in range(len(s["agents"]))
                                  for m, d in (("vor", 4), ("return_mean", 2))])
print(md_table(["lambda", "adversary vor", "adversary return", "good agent vor", "good agent return"], rows, 1))
PY
