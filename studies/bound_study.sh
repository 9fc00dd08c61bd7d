#!/usr/bin/env bash
# docs/results.md, "The variance bound for every agent": the demo's method (the multipliers
# started at 30 for the adversaries and 0 for the good agents, aiming 25% under delta) at 10
# seeds x 10,000 episodes, with MADDPG and the control (the multiplier held at 0), the
# default evaluation.
# Usage: bash studies/bound_study.sh OUT [SEEDS=10] [EPISODES=10000] [N,M ...]   (venv on PATH)
# BASE="DIR ..." copies each scenario's finished MADDPG stage, delta.json and control from an
# earlier reproduction of the same scenarios, seeds, episodes and evaluation: none of them
# depends on the multiplier's settings (the control holds it at 0), so they are the same runs.
# OPTIONS="--NAME VALUE ..." adds reproduce's training options, e.g. "--lr-lambda 0.03" (the
# demo's step: 0.1), "--schedule multiplier --lambda-max 300" or "--lambda-init 30 10".
# The recorded runs: runs/study/margin 10 10000 1,1 2,1 1,2 2,2 with
# BASE="runs/study/start30 runs/study/start30-1v2 runs/study/start30-2v2", and the same into
# runs/study/final with OPTIONS="--lr-lambda 0.03" BASE=runs/study/margin.
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/bound_study.sh OUT [SEEDS] [EPISODES] [N,M ...]" >&2; exit 2; }
out=$1
seeds=${2:-10}
episodes=${3:-10000}
shift $(($# < 3 ? $# : 3))
if [[ $# -gt 0 ]]; then scenarios=("$@"); else scenarios=(1,1 2,1 1,2 2,2); fi
if [[ -n ${BASE:-} && ! -e $out ]]; then
  # protocol.json first: reproduce continues a directory that has one
  python - "$out" "$seeds" "$episodes" "${scenarios[@]}" <<'PY'
import os
import sys
from pathlib import Path
from riskmarl.experiments.protocol import resolve
from riskmarl.algos.config import Config
from riskmarl.experiments.reproduce import open_dir
out, seeds, episodes, *scenarios = sys.argv[1:]
given = {"scenarios": tuple(scenarios), "seeds": int(seeds), "episodes": int(episodes)}
options = os.environ.get("OPTIONS", "").split()
starts = [i for i, o in enumerate(options) if o.startswith("--")] + [len(options)]
for i, j in zip(starts, starts[1:]):  # a flag and its values, e.g. --lambda-init 30 10
    name, values = options[i].removeprefix("--").replace("-", "_"), options[i + 1:j]
    default = getattr(Config, name)  # the type reproduce's option parses
    given[name] = tuple(type(default[0])(v) for v in values) if isinstance(default, tuple) else type(default)(*values)
open_dir(Path(out), "demo", resolve("demo", given), given, None)
PY
  for s in "${scenarios[@]}"; do
    name=${s/,/v}
    for b in $BASE; do
      [[ -f $b/$name/maddpg/eval.json ]] || continue
      mkdir -p "$out/$name"
      cp -r "$b/$name/maddpg" "$b/$name/delta.json" "$out/$name/"
      [[ -f $b/$name/rc-maddpg-actor-lambda0/eval.json ]] && cp -r "$b/$name/rc-maddpg-actor-lambda0" "$out/$name/"
      break
    done
  done
fi
riskmarl reproduce --preset demo --methods choice --scenarios "${scenarios[@]}" --seeds "$seeds" \
  --episodes "$episodes" ${OPTIONS:-} --out "$out"
riskmarl report "$out"
