"""How much of each agent's vor its own action noise causes, and what acting without it
costs: vor with every agent sampling, then with one agent at a time acting greedily
(argmax) while the others sample, beside the good team's summed episode return.

    python studies/own_noise_share.py RUN_DIR [--start-states 200] [--rollouts 32] [--per-seed]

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


if __name__ == "__main__":
    main()
