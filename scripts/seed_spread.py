"""How MADDPG's vor spreads over seeds, per scenario and agent of one or more reproductions:
the mean (from which delta is taken), the median, the smallest and largest seed, and the
share of seeds whose vor is above the mean. Where the mean sits far above the median, a few
seeds carry it, and the bound delta = mean / 2 is loose for the rest.

    python scripts/seed_spread.py DIR [DIR ...]        e.g. results/paper/method
    python scripts/seed_spread.py --join DIR DIR ...   the seeds of every DIR as one

Each DIR is a reproduction (DIR/<scenario>/maddpg/eval.json). Every DIR is read alone, or
with --join their seeds are pooled per scenario: the mean then is the one a reproduction
of all those seeds at once would take delta from.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from riskmarl.experiments.layout import read_summary
from riskmarl.experiments.tables import md_table


def rows(repros: list[Path]) -> list[list[str]]:
    """One row per scenario and agent of the MADDPG stages of ``repros``, their seeds pooled."""
    out = []
    for scenario in sorted({s.parent.name for r in repros for s in r.glob("*/maddpg")}):
        summaries = [d for r in repros if (d := read_summary(r / scenario / "maddpg")) is not None]
        if not summaries:
            continue
        vor = np.concatenate([np.asarray(d["per_seed"]["vor"]) for d in summaries])  # seeds x agents
        seeds = ", ".join(f"{d['seeds'][0]}-{d['seeds'][-1]}" for d in summaries)
        for i, agent in enumerate(summaries[0]["agents"]):
            v = vor[:, i]
            out.append([scenario, seeds, agent, f"{v.mean():.4f}", f"{np.median(v):.4f}",
                        f"{v.min():.4f}", f"{v.max():.4f}", f"{(v > v.mean()).sum()}/{len(v)}"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", type=Path, nargs="+", help="reproductions")
    ap.add_argument("--join", action="store_true", help="pool the seeds of every DIR per scenario")
    args = ap.parse_args()
    table = rows(args.dirs) if args.join else [r for d in args.dirs for r in rows([d])]
    if not table:
        ap.error("no */maddpg/eval.json in " + ", ".join(map(str, args.dirs)))
    print(md_table(["scenario", "seeds", "agent", "mean", "median", "min", "max", "above mean"], table, right_from=3))


if __name__ == "__main__":
    main()
