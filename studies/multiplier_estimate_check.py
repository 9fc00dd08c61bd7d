"""Does the multiplier see what the evaluation measures? For each seed and agent of a trained
RC-MADDPG run, the multiplier's Monte Carlo estimate of Lambda_hat(s0) (``rollout_states`` x
``rollout_samples`` rollouts, as in training) drawn many times at the final policies, against
the run's evaluated vor, both over the multiplier's target (1 - margin) delta_i; the mean of
the clipped relative error the ``normalised`` multiplier steps on (its estimate smoothed as in
training, approximately: a running mean of 1 / variance_ema estimates); and the final lambda.

    python studies/multiplier_estimate_check.py RUN_DIR [--draws 400]

RUN_DIR is a trained and evaluated ``riskmarl train`` directory (``variance_estimate="rollout"``).
A seed whose estimate agrees with its evaluation and whose lambda sits at lambda_max while
vor stays above the target is one whose policy did not lower its variance at any multiplier
the projection allows: not a fault of the estimate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import numpy as np

from riskmarl.algos import risk
from riskmarl.experiments.run import load_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--draws", type=int, default=400)
    args = ap.parse_args()
    trainer, runs, _ = load_run(args.run_dir)
    c = trainer.cfg
    target = np.asarray(risk.tightened_bound(c.deltas(), c.margin))
    evaluated = np.asarray(json.loads((args.run_dir / "eval.json").read_text())["per_seed"]["vor"])

    def estimate(actors, key):
        return trainer.rollout_start_state_variance(actors, key, c.rollout_states, c.rollout_samples)

    draws = jax.jit(jax.vmap(jax.vmap(estimate, in_axes=(None, 0)), in_axes=(0, None)))(
        runs.actors, jax.random.split(jax.random.PRNGKey(0), args.draws))
    draws = np.asarray(draws, np.float64)  # (seeds, draws, agents)
    window = max(1, round(1 / c.variance_ema))
    lam = np.asarray(runs.risk.lam)
    names = trainer.env.agent_names
    print(f"{'seed':>4} {'agent':<12} {'eval/target':>11} {'estimate/target':>15} {'median':>7} "
          f"{'clipped error':>13} {'lambda':>7}")
    for s in range(draws.shape[0]):
        for i, name in enumerate(names):
            x = draws[s, :, i]
            smoothed = np.convolve(x, np.ones(window) / window, mode="valid")
            error = np.clip((smoothed - target[i]) / target[i], -1, 1).mean()
            print(f"{c.seed + s:>4} {name:<12} {evaluated[s, i] / target[i]:>11.2f} {x.mean() / target[i]:>15.2f} "
                  f"{np.median(x) / target[i]:>7.2f} {error:>+13.2f} {lam[s, i]:>7.1f}")


if __name__ == "__main__":
    main()
