"""How good a gradient the rollout actor terms give at trained policies: per estimator
(``pathwise``, ``likelihood``) and rollouts per update, the gradient of each agent's own
Lambda_hat_i(s0) against smoothed central differences, its signal-to-noise per update, and
whether one update's step along it lowers vor on fresh draws.

    python studies/term_gradients.py RUN_DIR [--draws 64] [--budgets 16x8 64x8] [--seed-index 0]
                                     [--horizons 25 3 1]

RUN_DIR is a ``riskmarl train`` directory (its policies; any algorithm). For each agent i, at
the seed's actors, the direction u = the mean gradient over the first half of the draws
(normalised; its own parameters only) and, on the second half:
  grad.u      the estimator's mean along u, +- its standard error;
  snr         that mean over the draws' standard deviation (one update's signal to noise);
  fd(h).u     the estimate's central difference along u at step h, averaged over fresh draws
              with the same noise at +-h (common random numbers), +- its standard error;
  step        the change of vor on fresh draws after one update's step of relative size
              --step against each draw's own gradient, mean +- se, and the share of draws
              whose step lowered it.
  mean step   the same for one step against the mean gradient of all the draws (the
              averaging an optimiser's momentum does), three times that size.
Estimates of the variance bound's Lambda_hat (``Variance.of_returns``) in the run's dtype.
--horizons H < 25 truncate the pathwise gradient: the state's gradient is stopped every H
steps (a remedy for stiff contacts: a biased, shorter backward pass); the differences and
steps still measure the untruncated estimate.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from riskmarl.algos import actor_terms
from riskmarl.algos.config import Config
from riskmarl.algos.maddpg import Trainer
from riskmarl.experiments.run import load_run


def truncated(env, horizon: int):
    """``env`` with the state's gradient stopped at every step t with t % horizon == 0."""
    step = env.physics_step

    def physics_step(state, actions):
        cut = state.t % horizon == 0
        return step(jax.tree_util.tree_map(lambda x: jnp.where(cut, jax.lax.stop_gradient(x), x), state), actions)

    object.__setattr__(env, "physics_step", physics_step)  # a frozen dataclass: this copy only
    return env


def term_trainer(cfg: Config, name: str, states: int, rollouts: int, horizon: int | None = None) -> Trainer:
    """The run's environment and sizes with the rollout term ``name`` at this budget."""
    c = dataclasses.replace(cfg, algo="rc-maddpg", method="choice", constraint="actor", actor_variance=name,
                            delta=(0.0,), term_states=states, term_rollouts=rollouts, lambda_init=None)
    env = Trainer(c).env
    return Trainer(c, truncated(dataclasses.replace(env), horizon) if horizon else env)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--draws", type=int, default=64, help="independent updates' gradients per estimator and budget")
    p.add_argument("--budgets", nargs="+", default=["16x8", "64x8"], help="START_STATESxROLLOUTS per update")
    p.add_argument("--steps", nargs="+", type=float, default=[1e-3, 1e-2], help="the central differences' h")
    p.add_argument("--step", type=float, default=1e-2, help="one update's step, relative to the actor's norm")
    p.add_argument("--fresh", type=int, default=64, help="fresh draws (of the budget) per difference of vor")
    p.add_argument("--seed-index", type=int, default=0)
    p.add_argument("--horizons", nargs="+", type=int, default=[], help="also the pathwise term truncated to these")
    a = p.parse_args()
    base, runs, _ = load_run(a.run_dir)
    actors = jax.tree_util.tree_map(lambda x: x[a.seed_index], runs.actors)
    names = base.env.agent_names
    print(f"{a.run_dir}, seed {base.cfg.seed + a.seed_index}: {a.draws} draws per row, {a.fresh} fresh per difference")
    print(f"{'estimator':<11}{'budget':>7} {'agent':<12}{'grad.u':>17}{'snr':>6}"
          + "".join(f"{'fd(' + format(h, 'g') + ').u':>17}" for h in a.steps) + f"{'step dvor':>17}{'lower':>6}"
          + f"{'mean step dvor':>18}")
    for budget in a.budgets:
        states, rollouts = map(int, budget.split("x"))
        for name, horizon in [("pathwise", None), ("likelihood", None)] + [("pathwise", h) for h in a.horizons]:
            tr = term_trainer(base.cfg, name, states, rollouts, horizon)
            true_tr = term_trainer(base.cfg, name, states, rollouts)
            run = tr.init(0)
            term = actor_terms.TERMS[name]
            f = lambda acts, k: term(tr, run, acts, None, None, None, None, None, k)[:, 0]  # noqa: E731
            grads = jax.jit(jax.vmap(jax.grad(lambda acts, k: f(acts, k).sum()), in_axes=(None, 0)))(
                actors, jax.random.split(jax.random.PRNGKey(1), a.draws))
            estimate = jax.jit(jax.vmap(lambda acts, k: true_tr.risk.measure.of_returns(
                run, true_tr.rollout_returns(acts, k, states, rollouts)[0]), in_axes=(None, 0)))
            label = name if horizon is None else f"pathwise/{horizon}"
            fresh = jax.random.split(jax.random.PRNGKey(2), a.fresh)
            for i, agent in enumerate(names):
                flat, unravel = ravel_pytree(actors[i])
                g = jax.vmap(lambda p: ravel_pytree(p)[0])(grads[i])
                half = a.draws // 2
                u = g[:half].mean(0)
                u = u / jnp.linalg.norm(u)
                proj = np.asarray(g[half:] @ u)
                se = lambda x: x.std(ddof=1) / np.sqrt(len(x))  # noqa: E731
                moved = lambda v: tuple(unravel(v) if j == i else actors[j] for j in range(len(actors)))  # noqa: E731
                row = f"{label:<11}{budget:>7} {agent:<12}{proj.mean():>9.4f} ±{se(proj):<6.4f}"
                row += f"{proj.mean() / proj.std(ddof=1):>6.2f}"
                for h in a.steps:
                    fd = np.asarray((estimate(moved(flat + h * u), fresh) - estimate(moved(flat - h * u), fresh))[:, i]) / (2 * h)
                    row += f"{fd.mean():>9.4f} ±{se(fd):<6.4f}"
                # one update's step: against each draw's own gradient, its size a share of the actor's norm
                size = a.step * float(jnp.linalg.norm(flat))
                before = np.asarray(estimate(actors, fresh)[:, i])
                changes = []
                for gk in g[half:half + 8]:  # eight updates' steps
                    after = np.asarray(estimate(moved(flat - size * gk / jnp.linalg.norm(gk)), fresh)[:, i])
                    changes.append((after - before).mean())
                changes = np.array(changes)
                row += f"{changes.mean():>9.5f} ±{se(changes):<6.5f}{np.mean(changes < 0):>6.2f}"
                mean = g.mean(0)
                after = np.asarray(estimate(moved(flat - 3 * size * mean / jnp.linalg.norm(mean)), fresh)[:, i])
                row += f"{(after - before).mean():>10.5f} ±{se(after - before):<6.5f}"
                print(row, flush=True)


if __name__ == "__main__":
    main()
