"""How precisely an evaluation measured vor: per seed and agent, the bootstrap standard error
of vor over its start states, and how many start states would bring it to a target fraction.

    python studies/vor_precision.py RUN_DIR [RUN_DIR ...] [--target 0.05] [--resamples 2000] [--rollouts 8 16]

RUN_DIR holds an ``eval_returns.npz`` (``riskmarl evaluate`` or a stage of ``riskmarl
reproduce``). vor is the mean over S start states of the per-state variance of the return
over K rollouts (docs/algorithm.md, "Metrics"); its standard error is that of the mean over
start states, by resampling them. The S needed assumes the error falls as 1/sqrt(S), which
a heavy tail makes optimistic at small S. ``--rollouts`` repeats the analysis with only the
first K rollouts of each start state, to compare the cost S x K of a 5% error across K.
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
    p.add_argument("--rollouts", type=int, nargs="*", default=[], help="also with only the first K rollouts")
    a = p.parse_args()
    for run in a.run_dirs:
        with np.load(run / "eval_returns.npz") as data:
            all_returns, seeds = data["vor_returns"], data["seeds"]
        agents = json.loads((run / "eval.json").read_text())["agents"]
        S = all_returns.shape[1]
        for K in [all_returns.shape[2], *a.rollouts]:
            vor, se = precision(all_returns[:, :, :K], a.resamples)
            rel = se / vor
            need = np.ceil(S * (rel / a.target) ** 2).astype(int)
            print(f"{run}: S = {S} start states x K = {K} rollouts")
            for s, seed in enumerate(seeds):
                for i, agent in enumerate(agents):
                    print(f"  seed {seed} {agent:>12}: vor {vor[s, i]:.4f}  SE {se[s, i]:.4f} ({rel[s, i]:.1%})  "
                          f"S for {a.target:.0%}: {need[s, i]:,}")
            print(f"  worst seed per agent, S for {a.target:.0%} (rollouts S x K): "
                  + ", ".join(f"{agent} {need[:, i].max():,} ({need[:, i].max() * K:,})" for i, agent in enumerate(agents)))


if __name__ == "__main__":
    main()
