"""The table of scripts/task_study.sh: MADDPG, RC-MADDPG with the variance bound and with the
CVaR bound, every agent: vor, cvar_total, the bound, seeds within it, return, 95% CIs.

    python scripts/task_table.py runs/tasks/physical-deception
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from riskmarl.experiments.layout import read_summary
from riskmarl.experiments.tables import agent_ci, ci_text, md_table


def _within(summary: dict, i: int) -> str:
    """Seeds within the bound: by the point value (at 95% confidence)."""
    point = np.asarray(summary["satisfied"])[:, i]
    confident = np.asarray(summary["satisfied_95"])[:, i]
    return f"{point.sum()}/{len(point)} ({confident.sum()}/{len(point)})"


def table(out: pathlib.Path) -> str:
    scenario = next(p for p in (out / "vor").glob("[0-9]*v[0-9]*") if p.is_dir())
    runs = [("MADDPG", read_summary(scenario / "maddpg")),
            ("RC-MADDPG, vor <= delta", read_summary(next(scenario.glob("rc-maddpg-*")))),
            ("RC-MADDPG, cvar_total >= delta", read_summary(out / "cvar"))]
    rows = []
    for name, s in runs:
        if s is None:
            rows.append([name, "not evaluated"] + [""] * 6)
            continue
        for i, agent in enumerate(s["agents"]):
            bound = "" if "delta" not in s else f"{s['delta'][i]:.4f}"
            rows.append([name, agent, ci_text(agent_ci(s, "vor", i), 4), ci_text(agent_ci(s, "cvar_total", i), 3),
                         bound, "" if "delta" not in s else _within(s, i), ci_text(agent_ci(s, "return_mean", i), 2),
                         str(len(s["seeds"]))])
    header = ["run", "agent", "vor", "cvar_total", "delta", "seeds within delta (95%)", "return", "seeds"]
    return md_table(header, rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=pathlib.Path, help="the study's directory (scripts/task_study.sh's OUT)")
    print(table(parser.parse_args().out))


if __name__ == "__main__":
    main()
