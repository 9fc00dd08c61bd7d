"""Readings of "VOR" that the paper might have meant, for trained runs: which come near its scale?

    python studies/vor_readings.py RUN_DIR [RUN_DIR ...] [--start-states 1000] [--rollouts 16]

The paper prints VOR 0.653 for the good agent of (1,1) where our ``vor`` (the constraint's
quantity: E_s0[Var(R | s0)] of the discounted 25-step return) is about 0.01. Nothing is tuned
here; per run (mean over its seeds) and agent, and for the good team's summed return:

- ``vor``: ours (discounted 25-step return, variance over rollouts from each start state);
- ``vor_undisc``: the same of the undiscounted 25-step return;
- ``var_total`` / ``var_total_undisc``: the variance across episodes, start states included;
- ``reward_step_var``: the variance of the per-step reward r_t over every step of every episode;
- ``critic W-Q^2``: the critics' own estimate at the start states, where the run has moment
  critics (the paper's literal mechanism: ``variance_critic="second-moment"``); read from the
  run's eval.json (``vor_critic``, ``riskmarl evaluate``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.experiments.run import load_run


def readings(run_dir: Path, n_states: int, n_rollouts: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Each reading (seeds, agents + 1): the last column is the good team's summed return."""
    trainer, runs, _ = load_run(run_dir)
    env, T, gamma = trainer.env, trainer.T, trainer.cfg.gamma
    N = trainer.cfg.adversaries

    def episode(actors, state, key):  # per-step rewards (T, A) of one episode from ``state``
        def step(state, noise):
            acts = trainer.act(trainer.actor_outputs(actors, env.observations(state)), noise, "sample")
            state = env.physics_step(state, acts)
            return state, env.rewards(state)

        return jax.lax.scan(step, state, trainer.action_noise(actors, key, (T,)))[1]

    def one_seed(actors, key):
        k_s, k_r = jax.random.split(key)
        states = jax.vmap(env.reset_state)(jax.random.split(k_s, n_states))
        keys = jax.random.split(k_r, n_states * n_rollouts).reshape(n_states, n_rollouts, -1)
        return jax.vmap(lambda st, ks: jax.vmap(lambda k: episode(actors, st, k))(ks))(states, keys)

    keys = jax.random.split(jax.random.PRNGKey(seed), runs.episode_return.shape[0])
    r = np.asarray(jax.jit(jax.vmap(one_seed))(runs.actors, keys), np.float64)  # (seeds, S, K, T, A)
    r = np.concatenate([r, r[..., N:].sum(-1, keepdims=True)], axis=-1)  # + the good team
    disc = (r * gamma ** np.arange(T)[:, None]).sum(-2)  # (seeds, S, K, A+1)
    undisc = r.sum(-2)
    flat = lambda x: x.reshape(x.shape[0], -1, x.shape[-1])  # noqa: E731
    out = {
        "vor": disc.var(axis=2, ddof=1).mean(1),
        "vor_undisc": undisc.var(axis=2, ddof=1).mean(1),
        "var_total": flat(disc).var(axis=1, ddof=1),
        "var_total_undisc": flat(undisc).var(axis=1, ddof=1),
        "reward_step_var": flat(r).var(axis=1, ddof=1),
    }
    eval_json = run_dir / "eval.json"
    if eval_json.exists() and "vor_critic" in (summary := json.loads(eval_json.read_text()))["per_seed"]:
        critic = np.asarray(summary["per_seed"]["vor_critic"], np.float64)
        out["critic W-Q^2"] = np.concatenate([critic, np.full((critic.shape[0], 1), np.nan)], axis=1)
    return out, list(trainer.env.agent_names) + ["good team"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--start-states", type=int, default=1000)
    p.add_argument("--rollouts", type=int, default=16)
    a = p.parse_args()
    for run in a.run_dirs:
        values, names = readings(run, a.start_states, a.rollouts)
        print(f"{run} (mean over seeds; S = {a.start_states} x K = {a.rollouts})")
        print("| reading | " + " | ".join(names) + " |")
        print("|---|" + "---:|" * len(names))
        for k, v in values.items():
            print(f"| {k} | " + " | ".join(f"{x:.4f}" for x in np.nanmean(v, axis=0)) + " |")


if __name__ == "__main__":
    main()
