"""The table of studies/paper_length.sh: per scenario and agent, each method's vor over its
seeds (mean [95% bootstrap CI]), delta_i, the seeds under delta_i at the point value and at
95% confidence (eval.json's ``satisfied`` and ``satisfied_95``), and the agent's own return
beside MADDPG's; then the good team's cost against MADDPG and the paper's. OUT's methods
(OUT/NvM/METHOD/eval.json) stand beside results/paper/method's MADDPG and choice runs of the
same seeds (``choice, S=200``: evaluated at S = 200 x K = 32, its per-seed verdicts coarser).
Writes OUT/table.md and prints it.

    python studies/paper_length_table.py OUT
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from riskmarl.experiments.stats import bootstrap_ci

RESULTS = Path(__file__).resolve().parent.parent / "results" / "paper" / "method"
PAPER = json.loads((Path(__file__).resolve().parent.parent / "src" / "riskmarl" / "experiments"
                    / "paper_table1.json").read_text())["scenarios"]


def ci(values) -> str:
    mean, lo, hi = bootstrap_ci(np.asarray(values, np.float64))
    return f"{mean:.4g} [{lo:.4g}, {hi:.4g}]"


def good_return(ev: dict, seeds: int) -> np.ndarray:
    """The good team's summed mean return per seed, of the first ``seeds`` seeds."""
    ret = np.asarray(ev["per_seed"]["return_mean"])[:seeds]
    return ret[:, ev["team_members"]["good"]].sum(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    a = ap.parse_args()
    lines = ["| scenario | agent | method | vor | delta | under (95%) | own return | MADDPG's |",
             "|---|---|---|---|---|---|---|---|"]
    costs = []
    for folder in sorted(p for p in a.out.iterdir() if p.is_dir() and (RESULTS / p.name).is_dir()):
        maddpg = json.loads((RESULTS / folder.name / "maddpg" / "eval.json").read_text())
        runs = {m.name: json.loads((m / "eval.json").read_text()) for m in sorted(folder.iterdir())
                if (m / "eval.json").is_file()}
        if not runs:
            continue
        seeds = min(len(ev["per_seed"]["vor"]) for ev in runs.values())
        runs["choice, S=200"] = json.loads((RESULTS / folder.name / "rc-maddpg-actor" / "eval.json").read_text())
        for i, agent in enumerate(maddpg["agents"]):
            own_maddpg = np.asarray(maddpg["per_seed"]["return_mean"])[:seeds, i]
            for name, ev in runs.items():
                vor = np.asarray(ev["per_seed"]["vor"])[:seeds, i]
                under = np.asarray(ev["satisfied"])[:seeds, i].sum()
                under95 = np.asarray(ev["satisfied_95"])[:seeds, i].sum()
                lines.append(f"| {folder.name} | {agent} | {name} | {ci(vor)} | {ev['delta'][i]:.4g} | "
                             f"{under}/{seeds} ({under95}/{seeds}) | "
                             f"{ci(np.asarray(ev['per_seed']['return_mean'])[:seeds, i])} | {ci(own_maddpg)} |")
        base = good_return(maddpg, seeds).mean()
        paper = PAPER[folder.name]
        paper_cost = (paper["uncon_reward"] - paper["con_reward"]) / abs(paper["uncon_reward"])
        for name, ev in runs.items():
            cost = (base - good_return(ev, seeds)) / abs(base)
            costs.append(f"| {folder.name} | {name} | {ci(100 * cost)} | {100 * paper_cost:.1f} |")
    text = "\n".join(lines + ["", "Good team's reward cost against MADDPG (%; negative: better than MADDPG)", "",
                              "| scenario | method | cost (%) | paper's (%) |", "|---|---|---|---|"] + costs) + "\n"
    (a.out / "table.md").write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
