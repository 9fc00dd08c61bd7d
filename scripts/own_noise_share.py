"""How much of each agent's vor its own action noise causes: vor with every agent sampling,
then with one agent at a time acting greedily (argmax) while the others sample.

    python scripts/own_noise_share.py RUN_DIR [--start-states 200] [--rollouts 32]

RUN_DIR is a ``riskmarl train`` directory. Prints, per seed-averaged row, the vor of every
agent (discounted 25-step return, SPEC.md section 4) under each choice of greedy agent.
Keep-Away is deterministic given the joint action, so with every agent greedy vor is 0.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import risk
from riskmarl.networks import mlp_apply
from riskmarl.training import load_run


def vor_with_modes(trainer, actors, key, modes, start_states: int, rollouts: int):
    """vor (A,) of one seed's actors when agent i acts in ``modes[i]`` ("sample" or "argmax")."""
    env, gamma = trainer.env, trainer.cfg.gamma

    def rollout(state, k):
        def step(carry, xs):
            st, ret = carry
            t, noise_t = xs
            raw = [mlp_apply(p, o) for p, o in zip(actors, env.observations(st))]
            acts = jnp.stack([trainer._head(raw[i], noise_t[i], m) for i, m in enumerate(modes)], axis=-2)
            st = env.physics_step(st, acts)
            return (st, ret + gamma**t * env.rewards(st)), None

        noise = trainer.action_noise(k, (trainer.T,))
        zero = jnp.zeros((len(modes),), trainer.dtype)
        return jax.lax.scan(step, (state, zero), (jnp.arange(trainer.T), noise))[0][1]

    k_states, k_roll = jax.random.split(key)
    states = jax.vmap(env.reset_state)(jax.random.split(k_states, start_states))
    keys = jax.random.split(k_roll, start_states * rollouts).reshape(start_states, rollouts, -1)
    returns = jax.vmap(lambda s, ks: jax.vmap(lambda k: rollout(s, k))(ks))(states, keys)
    return risk.monte_carlo_vor(returns)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--start-states", type=int, default=200)
    p.add_argument("--rollouts", type=int, default=32)
    p.add_argument("--seed", type=int, default=3)
    a = p.parse_args()
    trainer, runs, _ = load_run(a.run_dir)
    names, A = trainer.env.agent_names, trainer.cfg.n_agents
    print("greedy agent      " + "  ".join(f"{n:>12}" for n in names))
    for greedy in [None] + list(range(A)):
        modes = tuple("argmax" if i == greedy else "sample" for i in range(A))
        f = jax.jit(lambda act: vor_with_modes(trainer, act, jax.random.PRNGKey(a.seed), modes,
                                               a.start_states, a.rollouts))
        per_seed = [np.asarray(f(jax.tree_util.tree_map(lambda x: x[s], runs.actors))) for s in range(trainer.cfg.seeds)]
        label = "none" if greedy is None else names[greedy]
        print(f"{label:<17} " + "  ".join(f"{v:>12.4f}" for v in np.mean(per_seed, axis=0)))


if __name__ == "__main__":
    main()
