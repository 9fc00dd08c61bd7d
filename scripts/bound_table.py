"""The table of docs/results.md, "The variance bound for every agent": per scenario and agent
of one or more reproductions with the demo's stages, delta, MADDPG's and the control's vor,
and per reproduction RC-MADDPG's vor, the seeds under delta (at 95% confidence), the agent's
return; and the good team's return against MADDPG's (its relative cost) beside the paper's.

    python scripts/bound_table.py LABEL=DIR [LABEL=DIR ...]

MADDPG and the control are read from the first DIR.
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from riskmarl.experiments.layout import paper_reward_cost, read_summary
from riskmarl.experiments.protocol import PRESETS
from riskmarl.experiments.tables import agent_ci, ci_text, md_table


def _within(summary: dict, i: int) -> str:
    point, confident = (np.asarray(summary[k])[:, i] for k in ("satisfied", "satisfied_95"))
    return f"{point.sum()}/{len(point)} ({confident.sum()}/{len(point)})"


def _good_team(summary: dict) -> float:
    return float(np.sum([summary["mean_ci"]["return_mean"]["agents"][i]["mean"]
                         for i in summary["team_members"]["good"]]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="LABEL=DIR")
    runs = [tuple(r.split("=", 1)) for r in ap.parse_args().runs]
    first = pathlib.Path(runs[0][1])
    for scenario in sorted(p for p in first.glob("[0-9]*v[0-9]*") if p.is_dir()):
        maddpg, control = read_summary(scenario / "maddpg"), read_summary(scenario / "rc-maddpg-actor-lambda0")
        rc = [(label, read_summary(pathlib.Path(d) / scenario.name / "rc-maddpg-actor")) for label, d in runs]
        rc = [(label, s) for label, s in rc if s is not None]
        if maddpg is None or control is None or not rc:
            continue
        header = ["agent", "delta", "MADDPG vor", "control vor"] + [
            f"{label}: {what}" for label, _ in rc for what in ("vor", "seeds <= delta (95%)", "return")]
        rows = []
        for i, agent in enumerate(maddpg["agents"]):
            row = [agent, f"{rc[0][1]['delta'][i]:.4f}", ci_text(agent_ci(maddpg, "vor", i), 4),
                   ci_text(agent_ci(control, "vor", i), 4)]
            for _, s in rc:
                row += [ci_text(agent_ci(s, "vor", i), 4, s["mean_ci"]["vor"]["agents"][i]["mean"] <= s["delta"][i]),
                        _within(s, i), f"{agent_ci(s, 'return_mean', i)[0]:.2f}"]
            rows.append(row)
        n, m = (int(x) for x in scenario.name.split("v"))
        base = _good_team(maddpg)
        costs = ", ".join(f"{label} {_good_team(s):.2f} ({(base - _good_team(s)) / abs(base):+.1%})" for label, s in rc)
        paper = paper_reward_cost(PRESETS["paper"], (n, m))
        print(f"({n},{m}): good team's return MADDPG {base:.2f}, control {_good_team(control):.2f}; {costs}; "
              f"paper's cost {'n/a' if paper is None else f'{paper:.1%}'}\n")
        print(md_table(header, rows, 1) + "\n")


if __name__ == "__main__":
    main()
