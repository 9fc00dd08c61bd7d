"""How sharp are a trained gumbel run's policies, and does a sharper one vary more? For each
seed and agent of a ``riskmarl train`` directory: the policy's mean largest action
probability (softmax of its logits) and the mean force |u| of its sampled action, over
``--episodes`` episodes from fresh start states, beside the evaluated vor over delta_i and
the final lambda. A variance term on the agent's own action noise can only make the gumbel
head deterministic by making its sample one-hot, full force in one of four directions
(docs/algorithm.md, "Where it still fails").

    python studies/action_sharpness.py RUN_DIR [--episodes 200]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.experiments.run import load_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args()
    trainer, runs, _ = load_run(args.run_dir)
    c, env = trainer.cfg, trainer.env
    if c.action_head != "gumbel":
        raise SystemExit("action_sharpness.py reads gumbel runs only")

    def episode(actors, key):
        def step(state, k):
            actions, logits = trainer.policy(actors, env.observations(state), k, "sample")
            top = jnp.stack([jax.nn.softmax(out).max(-1) for out in logits])
            force = jnp.hypot(actions[:, 1] - actions[:, 2], actions[:, 3] - actions[:, 4])
            return env.physics_step(state, actions), (top, force)

        k_reset, k_steps = jax.random.split(key)
        _, (top, force) = jax.lax.scan(step, env.reset_state(k_reset), jax.random.split(k_steps, trainer.T))
        return top.mean(0), force.mean(0)

    keys = jax.random.split(jax.random.PRNGKey(0), args.episodes)
    top, force = jax.jit(jax.vmap(jax.vmap(episode, in_axes=(None, 0)), in_axes=(0, None)))(runs.actors, keys)
    top, force = np.asarray(top).mean(1), np.asarray(force).mean(1)  # (seeds, agents)
    ev = json.loads((args.run_dir / "eval.json").read_text())
    vor, delta, lam = np.asarray(ev["per_seed"]["vor"]), np.asarray(ev["delta"]), np.asarray(runs.risk.lam)
    print(f"{'seed':>4} {'agent':<12} {'vor/delta':>9} {'lambda':>7} {'max prob':>8} {'|u|':>6}")
    for s in range(top.shape[0]):
        for i, name in enumerate(env.agent_names):
            print(f"{c.seed + s:>4} {name:<12} {vor[s, i] / delta[i]:>9.2f} {lam[s, i]:>7.1f} "
                  f"{top[s, i]:>8.3f} {force[s, i]:>6.3f}")
    for i, name in enumerate(env.agent_names):
        print(f"{name}: correlation over seeds of vor/delta with max prob "
              f"{np.corrcoef(vor[:, i], top[:, i])[0, 1]:+.2f}, with |u| {np.corrcoef(vor[:, i], force[:, i])[0, 1]:+.2f}")


if __name__ == "__main__":
    main()
