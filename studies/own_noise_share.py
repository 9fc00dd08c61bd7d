"""How much of each agent's vor its own action noise causes, and what acting without it
costs: vor with every agent sampling, then with one agent at a time acting greedily
(argmax) while the others sample, beside the good team's summed episode return. With
--scales, the agent's own noise scaled instead (the knob of ``--method noise``: its actor's
``noise``), one row per agent and scale, its own return beside the good team's.

    python studies/own_noise_share.py RUN_DIR [--start-states 200] [--rollouts 32] [--per-seed]
        [--scales 0.5 0.25 0.1 0]

RUN_DIR is a ``riskmarl train`` directory. Prints, per choice of greedy agent, every agent's
vor (discounted 25-step return, docs/algorithm.md, "Metrics") and the good team's undiscounted
return from the same rollouts, averaged over seeds, or with --per-seed one row per seed.
Keep-Away is deterministic given the joint action, so with every agent greedy vor is 0.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from riskmarl.algos import risk
from riskmarl.experiments.run import load_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--start-states", type=int, default=200)
    p.add_argument("--rollouts", type=int, default=32)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--per-seed", action="store_true", help="one row per seed, not their mean")
    p.add_argument("--scales", type=float, nargs="*", default=(), help="own-noise scales in place of greedy")
    a = p.parse_args()
    trainer, runs, _ = load_run(a.run_dir)
    env, A = trainer.env, trainer.cfg.n_agents
    key = jax.random.PRNGKey(a.seed)

    sample = trainer.act

    def acting(greedy):
        """The trainer's ``act`` with agent ``greedy`` at its argmax (None: every agent samples)."""
        def act(raw, noise, mode):
            actions = sample(raw, noise, mode)
            return actions if greedy is None else actions.at[..., greedy, :].set(sample(raw, noise, "argmax")[..., greedy, :])
        return act

    def vor_and_good_return(actors):  # both from the same rollouts (the same key)
        discounted, undiscounted, _ = trainer.rollout_returns(actors, key, a.start_states, a.rollouts)
        return risk.monte_carlo_vor(discounted), undiscounted[..., env.n_adversaries:].sum(-1).mean()

    seeds = range(trainer.cfg.seed, trainer.cfg.seed + trainer.cfg.seeds)
    if a.scales:
        return scaled(trainer, runs, key, a, seeds)
    print(("seed " if a.per_seed else "") + f"{'greedy agent':<16} " + "  ".join(f"{n:>12}" for n in env.agent_names)
          + f"  {'good return':>11}")
    for greedy in [None] + list(range(A)):
        trainer.act = acting(greedy)  # what the rollouts take, until the next choice
        f = jax.jit(lambda actors: vor_and_good_return(actors))  # noqa: B023 (a new function: traced anew)
        out = [f(jax.tree_util.tree_map(lambda x: x[s], runs.actors)) for s in range(trainer.cfg.seeds)]
        vor = np.array([np.asarray(v) for v, _ in out])
        ret = np.array([float(r) for _, r in out])
        label = "none" if greedy is None else env.agent_names[greedy]
        rows = zip(seeds, vor, ret) if a.per_seed else [(None, vor.mean(0), ret.mean())]
        for seed, v, r in rows:
            print(("" if seed is None else f"{seed:>4} ") + f"{label:<16} " + "  ".join(f"{x:>12.4f}" for x in v)
                  + f"  {r:>11.2f}")


def scaled(trainer, runs, key, a, seeds) -> None:
    """One row per (agent, scale): every agent's vor, the scaled agent's own return and the good
    team's, with that agent's noise scale set to ``scale`` and the others' kept."""
    env = trainer.env

    def measure(actors):
        discounted, undiscounted, _ = trainer.rollout_returns(actors, key, a.start_states, a.rollouts)
        return risk.monte_carlo_vor(discounted), undiscounted.mean((0, 1))

    f = jax.jit(measure)
    print(("seed " if a.per_seed else "") + f"{'agent':<12} {'scale':>5} " + "  ".join(f"{n:>12}" for n in env.agent_names)
          + f"  {'own return':>10}  {'good return':>11}")
    for i, name in enumerate(env.agent_names):
        for scale in (1.0, *a.scales):
            out = []
            for s in range(trainer.cfg.seeds):
                actors = jax.tree_util.tree_map(lambda x: x[s], runs.actors)  # noqa: B023
                actors = tuple({**p, "noise": p["noise"] * scale} if j == i else p for j, p in enumerate(actors))
                vor, ret = f(actors)
                out.append((np.asarray(vor), np.asarray(ret)))
            vor, ret = np.array([v for v, _ in out]), np.array([r for _, r in out])
            good = ret[:, env.n_adversaries:].sum(-1)
            rows = zip(seeds, vor, ret[:, i], good) if a.per_seed else [(None, vor.mean(0), ret[:, i].mean(), good.mean())]
            for seed, v, own, g in rows:
                print(("" if seed is None else f"{seed:>4} ") + f"{name:<12} {scale:>5.2f} "
                      + "  ".join(f"{x:>12.4f}" for x in v) + f"  {own:>10.2f}  {g:>11.2f}")


if __name__ == "__main__":
    main()
