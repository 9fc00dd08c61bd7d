#!/usr/bin/env bash
# docs/results.md, "What moves the good agent's variance": the demo's method on (1,1) at 10
# seeds x 10,000 episodes, each team's multiplier aimed at its own fraction of delta (the
# margin per team: ADV_FRACTION = 1 - the adversary's margin), or the good agent's multiplier
# left at 0 (GOOD_FRACTION = off). delta from a reproduction's delta.json (recorded: the bound
# study's, runs/study/margin/1v1/delta.json), the protocol's seeds and evaluation, so each run
# compares with that study's.
# Usage: bash studies/good_agent_probe.sh OUT ADV_FRACTION GOOD_FRACTION DELTA_JSON [OPTION ...]
# (venv on PATH); OPTIONs go to riskmarl train, e.g. --lambda-max 300 or --lr-lambda 0.03.
set -euo pipefail
if [[ $# -lt 4 ]]; then echo "usage: bash studies/good_agent_probe.sh OUT ADV_FRACTION GOOD_FRACTION DELTA_JSON [OPTION ...]" >&2; exit 2; fi
out=$1
adv=$2
good=$3
deltas=$4
shift 4
read -r d_adv d_good < <(python - "$deltas" "$adv" "$good" <<'PY'
import json, sys
path, adv, good = sys.argv[1:]
d = json.load(open(path))["delta"]
print(d[0] * float(adv), 1e6 if good == "off" else d[1] * float(good))
PY
)
riskmarl train --algo rc-maddpg --constraint actor --actor-variance step --variance-critic direct \
  --variance-estimate rollout --multiplier normalised --lr-lambda 0.1 --variance-ema 0.05 \
  --lambda-init 30 0 --delta "$d_adv" "$d_good" --seeds 10 --episodes 10000 --chunk-episodes 200 "$@" --out "$out"
riskmarl evaluate "$out"
