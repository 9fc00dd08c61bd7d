"""How precisely an evaluation measured vor: per seed and agent, the bootstrap standard error
of vor over its start states, and how many start states would bring it to a target fraction.

    python scripts/vor_precision.py RUN_DIR [RUN_DIR ...] [--target 0.05] [--resamples 2000]

RUN_DIR holds an ``eval_returns.npz`` (``riskmarl evaluate`` or a stage of ``riskmarl
reproduce``). vor is the mean over S start states of the per-state variance of the return
over K rollouts (docs/algorithm.md, "Metrics"); its standard error is that of the mean over
start states, by resampling them. The S needed assumes the error falls as 1/sqrt(S), which
a heavy tail makes optimistic at small S.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def precision(returns: np.ndarray, resamples: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(vor, bootstrap standard error), each (seeds, agents), from returns (seeds, S, K, agents)."""
    per_state = np.asarray(returns, np.float64).var(axis=2, ddof=1)  # (seeds, S, agents)
    idx = np.random.default_rng(seed).integers(0, per_state.shape[1], (resamples, per_state.shape[1]))
    return per_state.mean(axis=1), per_state[:, idx, :].mean(axis=2).std(axis=1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--target", type=float, default=0.05, help="standard error as a fraction of vor")
    p.add_argument("--resamples", type=int, default=2000)
    a = p.parse_args()
    for run in a.run_dirs:
        with np.load(run / "eval_returns.npz") as data:
            returns, seeds = data["vor_returns"], data["seeds"]
        agents = json.loads((run / "eval.json").read_text())["agents"]
        vor, se = precision(returns, a.resamples)
        S = returns.shape[1]
        print(f"{run}: S = {S} start states x K = {returns.shape[2]} rollouts")
        for s, seed in enumerate(seeds):
            for i, agent in enumerate(agents):
                rel = se[s, i] / vor[s, i]
                need = int(np.ceil(S * (rel / a.target) ** 2))
                print(f"  seed {seed} {agent:>12}: vor {vor[s, i]:.4f}  SE {se[s, i]:.4f} ({rel:.1%})  "
                      f"S for {a.target:.0%}: {need:,}")


if __name__ == "__main__":
    main()
