"""How MADDPG's vor spreads over seeds, per scenario and agent of each of one or more
reproductions: the mean (from which delta is taken), the median, the smallest and largest seed,
and the share of seeds whose vor is above the mean. Where the mean sits far above the median, a
few seeds carry it, and the bound delta = mean / 2 is loose for the rest.

    python studies/seed_spread.py DIR [DIR ...]        e.g. results/paper/method

Each DIR is a reproduction (DIR/<scenario>/maddpg/eval.json), read alone. The mean over the
seeds of several at once (what a reproduction of all of them would take delta from) is the
MADDPG vor of their pooled Table 1: `riskmarl pool OUT DIR DIR ...`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from riskmarl.experiments.layout import read_summary
from riskmarl.experiments.tables import md_table


def rows(repro: Path) -> list[list[str]]:
    """One row per scenario and agent of the MADDPG stages of ``repro``."""
    out = []
    for stage in sorted(repro.glob("*/maddpg")):
        summary = read_summary(stage)
        if summary is None:
            continue
        vor = np.asarray(summary["per_seed"]["vor"])  # seeds x agents
        seeds = f"{summary['seeds'][0]}-{summary['seeds'][-1]}"
        for i, agent in enumerate(summary["agents"]):
            v = vor[:, i]
            out.append([stage.parent.name, seeds, agent, f"{v.mean():.4f}", f"{np.median(v):.4f}",
                        f"{v.min():.4f}", f"{v.max():.4f}", f"{(v > v.mean()).sum()}/{len(v)}"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", type=Path, nargs="+", help="reproductions")
    args = ap.parse_args()
    table = [r for d in args.dirs for r in rows(d)]
    if not table:
        ap.error("no */maddpg/eval.json in " + ", ".join(map(str, args.dirs)))
    print(md_table(["scenario", "seeds", "agent", "mean", "median", "min", "max", "above mean"], table, right_from=3))


if __name__ == "__main__":
    main()
