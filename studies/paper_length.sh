#!/usr/bin/env bash
# docs/results.md, "The agents' own noise steered, at the paper's length": an RC-MADDPG method
# (default METHOD=noise) at 60,000 episodes on Keep-Away's scenarios, seeds 0..SEEDS-1, with
# the deltas of results/paper (half the mean vor of its seeds 0-9's MADDPG), evaluated at the
# defaults (1000 episodes, vor over S = 24,000 x K = 8), then the table of
# studies/paper_length_table.py beside results/paper's MADDPG and choice method (seeds 0-9).
#   bash studies/paper_length.sh OUT [SEEDS=10] [N,M ...=1,1 2,1 1,2 2,2]   (venv on PATH)
# METHOD=choice trains the current method the same way: the like-for-like pair at S = 24,000.
# Resumable: rerun the same command after a stop (each run checkpoints every 5 minutes and on
# SIGINT/SIGTERM; a finished one is skipped).
set -euo pipefail
[[ $# -ge 1 ]] || { echo "usage: bash studies/paper_length.sh OUT [SEEDS] [N,M ...]" >&2; exit 2; }
out=$1
seeds=${2:-10}
shift $(($# < 2 ? $# : 2))
if [[ $# -gt 0 ]]; then scenarios=("$@"); else scenarios=(1,1 2,1 1,2 2,2); fi
method=${METHOD:-noise}
here=$(dirname "$0")
for scenario in "${scenarios[@]}"; do
  n=${scenario%,*}; m=${scenario#*,}
  delta=$(python -c "import json, sys; print(*json.load(open(sys.argv[1]))['delta'])" \
    "$here/../results/paper/method/${n}v${m}/delta.json")
  run="$out/${n}v${m}/$method"
  args=(--algo rc-maddpg --method "$method" --adversaries "$n" --good "$m" --seeds "$seeds" --episodes 60000
        --delta $delta --out "$run")
  if [ -f "$run/params.npz" ]; then :
  elif [ -d "$run" ]; then riskmarl train "${args[@]}" --resume
  else riskmarl train "${args[@]}"; fi
  [ -f "$run/eval.json" ] || riskmarl evaluate "$run"
done
python "$here/paper_length_table.py" "$out"
