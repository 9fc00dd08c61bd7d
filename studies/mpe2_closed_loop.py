"""A run's policies in closed loop inside the real mpe2 package against riskmarl's environment:
mean undiscounted episode return per agent in each, with 95% CIs, and whether they agree.

    python studies/mpe2_closed_loop.py RUN_DIR [--episodes 1000] [--run-index 0]

The run must be trained with ``--dynamics mpe2`` (the package's physics); its policy acts
(sampled, as in evaluation) on mpe2's own observations in mpe2's own episodes (``continuous``
actions), from mpe2's start states. The two means agree when their difference is within 1.96
standard errors of the difference (the episodes are independent).
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import numpy as np

Z = 1.959963984540054


def mpe2_env(env):
    """The mpe2 parallel environment of a riskmarl task, continuous actions, 25-step episodes."""
    from mpe2 import simple_adversary_v3, simple_push_v3, simple_tag_v4

    if env.name == "keepaway":
        return simple_push_v3.parallel_env(max_cycles=env.max_steps, continuous_actions=True)
    if env.name == "physical-deception":
        return simple_adversary_v3.parallel_env(N=env.n_agents - 1, max_cycles=env.max_steps, continuous_actions=True)
    return simple_tag_v4.parallel_env(num_good=env.n_agents - env.n_adversaries, num_adversaries=env.n_adversaries,
                                      num_obstacles=env.n_landmarks, max_cycles=env.max_steps, continuous_actions=True)


def mpe2_returns(trainer, actors, episodes: int, seed: int = 0) -> np.ndarray:
    """Undiscounted returns (episodes, A) of ``actors`` (one seed's) acting in mpe2."""
    if trainer.cfg.dynamics != "mpe2":
        raise SystemExit("the run was trained with --dynamics classic; mpe2's package runs the mpe2 dynamics")
    ref = mpe2_env(trainer.env)
    names = list(trainer.env.agent_names)
    act = jax.jit(lambda obs, key: trainer.policy(actors, obs, key, "sample")[0])
    key = jax.random.PRNGKey(seed)
    out = np.zeros((episodes, len(names)))
    for e in range(episodes):
        obs, _ = ref.reset(seed=seed * 1_000_003 + e)
        for _ in range(trainer.env.max_steps):
            key, k = jax.random.split(key)
            actions = np.asarray(act(tuple(np.asarray(obs[n], np.float32) for n in names), k))
            obs, rewards, _, _, _ = ref.step(dict(zip(names, actions)))
            out[e] += [rewards[n] for n in names]
    ref.close()
    return out


def riskmarl_returns(trainer, actors, episodes: int, seed: int = 0) -> np.ndarray:
    """Undiscounted returns (episodes, A) of ``actors`` in riskmarl's environment."""
    k_states, k_noise = jax.random.split(jax.random.PRNGKey(seed))
    states = jax.vmap(trainer.env.reset_state)(jax.random.split(k_states, episodes))
    one = lambda st, k: trainer.rollout(actors, st, k, trainer.T, "sample")[1]  # noqa: E731
    return np.asarray(jax.jit(jax.vmap(one))(states, jax.random.split(k_noise, episodes)), np.float64)


def compare(a: np.ndarray, b: np.ndarray) -> list[dict]:
    """Per agent: both means with 95% CIs and whether they agree."""
    rows = []
    for i in range(a.shape[1]):
        (ma, sa), (mb, sb) = [(x[:, i].mean(), x[:, i].std(ddof=1) / np.sqrt(len(x))) for x in (a, b)]
        rows.append({"riskmarl": (ma, ma - Z * sa, ma + Z * sa), "mpe2": (mb, mb - Z * sb, mb + Z * sb),
                     "agree": abs(ma - mb) <= Z * np.hypot(sa, sb)})
    return rows


def main() -> None:
    from riskmarl.experiments.tables import ci_text, md_table
    from riskmarl.experiments.run import load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=pathlib.Path)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--run-index", type=int, default=0, help="which of the run's seeds (0 = its first)")
    a = parser.parse_args()
    trainer, runs, _ = load_run(a.run_dir)
    actors = jax.tree_util.tree_map(lambda x: x[a.run_index], runs.actors)
    rows = compare(riskmarl_returns(trainer, actors, a.episodes), mpe2_returns(trainer, actors, a.episodes))
    print(f"{trainer.env.name} {trainer.cfg.adversaries}v{trainer.cfg.good}, seed {trainer.cfg.seed + a.run_index}, "
          f"{a.episodes} episodes each: mean undiscounted return [95% CI]")
    print(md_table(["agent", "riskmarl", "mpe2", "agree"],
                   [[n, ci_text(r["riskmarl"], 3), ci_text(r["mpe2"], 3), "yes" if r["agree"] else "NO"]
                    for n, r in zip(trainer.env.agent_names, rows)], right_from=1))


if __name__ == "__main__":
    main()
