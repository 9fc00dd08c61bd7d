"""Is the evaluated policy the one the multiplier saw? For each agent of evaluated
``riskmarl train`` directories: the evaluated vor of the final policy over the mean of the
multiplier's estimates Lambda_hat(s0) in the training's last ``--last`` episodes
(metrics.csv's risk_s0, one 16 x 8 rollout estimate per logged chunk), as the median and
range over seeds. Near 1 the final policy is one of those the multiplier steered; above 1
it varies more than they did on average.

    python studies/estimate_drift.py RUN_DIR [RUN_DIR ...] [--last 2000]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dirs", type=Path, nargs="+")
    ap.add_argument("--last", type=int, default=2000)
    args = ap.parse_args()
    for run_dir in args.run_dirs:
        ev = json.loads((run_dir / "eval.json").read_text())
        vor = np.asarray(ev["per_seed"]["vor"])
        rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
        end = max(int(r["episode"]) for r in rows)
        cells = []
        for i, agent in enumerate(ev["agents"]):
            ratio = []
            for s, seed in enumerate(ev["seeds"]):
                est = [float(r["risk_s0"]) for r in rows if r["agent"] == agent and int(r["seed"]) == seed
                       and int(r["episode"]) > end - args.last and r["risk_s0"]]
                ratio.append(vor[s, i] / np.mean(est) if est else np.nan)
            ratio = np.asarray(ratio)
            cells.append(f"{agent} {np.nanmedian(ratio):.2f} [{np.nanmin(ratio):.2f}, {np.nanmax(ratio):.2f}]")
        print(f"{run_dir}: vor / mean estimate (median [range] over seeds): " + "; ".join(cells))


if __name__ == "__main__":
    main()
