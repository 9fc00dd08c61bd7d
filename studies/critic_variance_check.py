"""Does the critic see the variance the policies make? In Keep-Away, deterministic given the
joint action, Var(R | s0) = E[sum_t gamma^(2t) Var_a Q(x_t, a)] exactly for the true Q
(``risk.action_variance``'s docstring). For each seed and agent of a trained run this
prints that sum with the run's own critic Q_i (``--samples`` joint actions of the policies
per visited state, along ``--rollouts`` rollouts from each of ``--start-states`` start
states) beside the evaluated vor. Where the sum falls far short of vor, the critic's
values of the actions the policies take do not carry the variance, and a variance term
built on them cannot see it.

    python studies/critic_variance_check.py RUN_DIR [--start-states 100] [--rollouts 4] [--samples 32]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos import risk
from riskmarl.experiments.run import load_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--start-states", type=int, default=100)
    ap.add_argument("--rollouts", type=int, default=4)
    ap.add_argument("--samples", type=int, default=32)
    args = ap.parse_args()
    trainer, runs, _ = load_run(args.run_dir)
    c, env, T = trainer.cfg, trainer.env, trainer.T
    gamma = jnp.asarray(c.gamma, trainer.dtype)

    def rollout(actors, q_critics, key):
        """sum_t gamma^(2t) Var_a Q_i(x_t, a) along one rollout of the policies, (A,)."""
        def step(carry, xs):
            state, total = carry
            t, k = xs
            k_act, k_var = jax.random.split(k)
            obs = env.observations(state)
            acts = jax.vmap(lambda kk: trainer.policy(actors, obs, kk, "sample")[0])(jax.random.split(k_var, args.samples))
            q = jax.vmap(lambda a: trainer.critics_apply(q_critics, trainer.critic_input(obs, a, t)))(acts)
            total = total + gamma ** (2 * t) * risk.action_variance(q)
            action = trainer.policy(actors, obs, k_act, "sample")[0]
            return (env.physics_step(state, action), total), None

        k_reset, k_steps = jax.random.split(key)
        init = (env.reset_state(k_reset), jnp.zeros((c.n_agents,), trainer.dtype))
        (_, total), _ = jax.lax.scan(step, init, (jnp.arange(T), jax.random.split(k_steps, T)))
        return total

    keys = jax.random.split(jax.random.PRNGKey(0), args.start_states * args.rollouts)
    per_seed = jax.vmap(lambda a, q: jax.vmap(lambda k: rollout(a, q, k))(keys))
    predicted = np.asarray(jax.jit(per_seed)(runs.actors, runs.critics["q"])).mean(1)  # (seeds, agents)
    ev = json.loads((args.run_dir / "eval.json").read_text())
    vor, lam = np.asarray(ev["per_seed"]["vor"]), np.asarray(runs.risk.lam)
    delta = np.asarray(ev.get("delta", np.full(vor.shape[1], np.nan)))  # MADDPG has none
    print(f"{'seed':>4} {'agent':<12} {'vor':>7} {'vor/delta':>9} {'critic sum/vor':>14} {'lambda':>7}")
    for s in range(vor.shape[0]):
        for i, name in enumerate(env.agent_names):
            print(f"{c.seed + s:>4} {name:<12} {vor[s, i]:>7.4f} {vor[s, i] / delta[i]:>9.2f} "
                  f"{predicted[s, i] / vor[s, i]:>14.2f} {lam[s, i]:>7.1f}")


if __name__ == "__main__":
    main()
