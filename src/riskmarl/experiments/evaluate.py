"""The simulation of an evaluation (docs/algorithm.md, "Metrics"): every return the metrics need,
for all seeds at once, jitted and vmapped over seeds x start states x rollouts
(:func:`simulate_returns`); :func:`evaluate_runs` then summarises them
(:mod:`riskmarl.experiments.eval_stats`). What is simulated, and the eval.json and
eval_returns.npz it gives: docs/eval-schema.md."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos import Algorithm, RunState
from riskmarl.errors import ConfigError
from riskmarl.experiments.eval_stats import summarise_returns
from riskmarl.experiments.progress import Progress


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """How much to simulate; defaults are those of docs/algorithm.md, "Metrics"."""

    episodes: int = 1000
    start_states: int = 24_000
    """Start states S of ``vor``: the per-state variance is heavy-tailed (docs/algorithm.md,
    "Metrics"); at this S a trained agent's standard error is about 5% or less."""
    rollouts: int = 8
    """Rollouts K per start state: at a given cost S x K, fewer rollouts from more start states
    measure ``vor`` more precisely (docs/algorithm.md, "Metrics")."""
    continuing_steps: int = 200
    """Total length of a ``vor_continuing`` rollout (gamma^200 ~ 3e-5: the tail is negligible)."""
    continuing_start_states: int = 200
    """The first this many of the ``vor`` start states (all, if fewer) also run on to
    ``continuing_steps`` for ``vor_continuing``: such a rollout costs 8x an episode, and that
    metric (a check of the critics) needs no more."""
    actions: Literal["sample", "argmax"] = "sample"
    max_batch: int = 4096
    """Rollouts simulated at once: bounds memory. 4096 was the fastest on the 2-core CPU
    (32768 ran 1.8x slower, half of it in page faults); raise it on a GPU."""

    def validate(self, episode_steps: int) -> "EvalSettings":
        for name in ("episodes", "rollouts"):  # a variance needs two samples
            v = getattr(self, name)
            if not isinstance(v, int) or v < 2:
                raise ConfigError(f"{name} must be an integer >= 2, got {v!r}")
        for name in ("start_states", "max_batch", "continuing_start_states"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.continuing_steps, int) or self.continuing_steps < episode_steps:
            raise ConfigError(f"continuing_steps must be an integer >= {episode_steps}, got {self.continuing_steps!r}")
        if self.actions not in ("sample", "argmax"):
            raise ConfigError(f"actions must be 'sample' or 'argmax', got {self.actions!r}")
        return self


# ---------------------------------------------------------------------- simulation
# Three jitted functions: the draws and the critics' estimate do not depend on the
# action mode, so evaluating a second mode compiles only the rollouts again. Random
# draws are few and batched (one split per stream): on XLA:CPU every vectorised random
# call site costs about a second of compile time.


@functools.partial(jax.jit, static_argnums=(0, 4, 5, 6))
def _rollouts(trainer: Algorithm, actors, states, keys, n_steps: int, mode: str, chunk: int):
    """K rollouts from each of n start states, every seed: three arrays (S, n, K, A).

    ``actors`` carry the seed axis, ``states`` (S, n), ``keys`` (S, n, K) one per
    rollout. Start states go ``chunk`` at a time (all seeds and rollouts of a chunk in
    one batch) to bound memory; the last chunk is padded and the padding dropped.
    """
    S, n = keys.shape[:2]
    n_chunks = -(-n // chunk)
    idx = jnp.arange(n_chunks * chunk) % n

    def chunked(x):  # (S, n, ...) -> (n_chunks, S, chunk, ...)
        x = jnp.take(x, idx, axis=1)
        return x.reshape((S, n_chunks, chunk) + x.shape[2:]).swapaxes(0, 1)

    def one_chunk(xs):
        def per_state(a, state, ks):
            return jax.vmap(lambda k: trainer.rollout(a, state, k, n_steps, mode))(ks)

        return jax.vmap(jax.vmap(per_state, in_axes=(None, 0, 0)))(actors, *xs)

    out = jax.lax.map(one_chunk, jax.tree_util.tree_map(chunked, (states, keys)))
    return tuple(o.swapaxes(0, 1).reshape((S, n_chunks * chunk) + o.shape[3:])[:, :n] for o in out)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _draws(trainer: Algorithm, episodes: int, start_states: int, rollouts: int, seed_keys):
    """Per seed: the start states of the episodes then of ``vor`` (S, E + S0), one key per
    episode then per ``vor`` rollout (S, E + S0 * K), and the critics' key (S,)."""

    def one_seed(seed_key):
        k_states, k_noise, k_critic = jax.random.split(seed_key, 3)
        states = jax.vmap(trainer.env.reset_state)(jax.random.split(k_states, episodes + start_states))
        return states, jax.random.split(k_noise, episodes + start_states * rollouts), k_critic

    return jax.vmap(one_seed)(seed_keys)


@functools.partial(jax.jit, static_argnums=(0,))
def _critic_states(trainer: Algorithm, critics, actors, states, keys):
    """``Algorithm.state_variance`` at each seed's start states: (S, n, A)."""

    def one_seed(critics, actors, states, key):
        obs = jax.vmap(trainer.env.observations)(states)
        return trainer.state_variance(critics, actors, obs, states.t, key).T

    return jax.vmap(one_seed)(critics, actors, states, keys)


# ---------------------------------------------------------------------- driver
def _n_seeds(runs: RunState, n_agents: int) -> int:
    shape = np.shape(runs.episode_return)
    if len(shape) != 2 or shape[1] != n_agents:
        raise ValueError(f"runs must be stacked over seeds (episode_return of shape (S, {n_agents})), got {shape}")
    return shape[0]


def simulate_returns(trainer: Algorithm, runs: RunState, key, settings: EvalSettings,
                     progress: Progress | None = None) -> dict[str, np.ndarray]:
    """Every return (and critic estimate) the metrics need, as ``eval_returns.npz`` holds them;
    each simulation is a phase of ``progress``."""
    c = trainer.cfg
    S, E, S0, K = _n_seeds(runs, c.n_agents), settings.episodes, settings.start_states, settings.rollouts
    moments = "moment" in trainer.critic_names  # the variance critics vor_critic reads
    n_phases = 4 if moments else 3

    def phase(i: int, text: str):
        return contextlib.nullcontext() if progress is None else progress.phase(f"{text} ({i}/{n_phases})")

    seeds = c.seed + np.arange(S)
    seed_keys = jax.vmap(lambda s: jax.random.fold_in(key, s))(jnp.asarray(seeds))
    with phase(1, f"drawing {E + S0:,} start states per seed"):
        states, noise, k_critic = jax.block_until_ready(_draws(trainer, E, S0, K, seed_keys))
    cut = lambda a, b: jax.tree_util.tree_map(lambda x: x[:, a:b], states)  # noqa: E731
    ep_states, vor_states = cut(0, E), cut(E, E + S0)
    ep_keys = noise[:, :E].reshape((S, E, 1) + noise.shape[2:])
    vor_keys = noise[:, E:].reshape((S, S0, K) + noise.shape[2:])
    chunk = lambda n, k: min(n, max(1, settings.max_batch // (S * k)))  # noqa: E731
    mode = settings.actions

    with phase(2, f"{E:,} episodes per seed"):
        ep_disc, ep_undisc, _ = jax.block_until_ready(
            _rollouts(trainer, runs.actors, ep_states, ep_keys, trainer.T, mode, chunk(E, 1)))
    Sc = min(S0, settings.continuing_start_states)
    first = lambda tree, a, b: jax.tree_util.tree_map(lambda x: x[:, a:b], tree)  # noqa: E731
    with phase(3, f"vor: {S0:,} start states x {K} rollouts per seed"):
        vor_disc, _, cont_disc = _rollouts(trainer, runs.actors, first(vor_states, 0, Sc), vor_keys[:, :Sc],
                                           settings.continuing_steps, mode, chunk(Sc, K))
        if Sc < S0:  # the other start states' rollouts end with their episode
            rest, _, _ = _rollouts(trainer, runs.actors, first(vor_states, Sc, S0), vor_keys[:, Sc:], trainer.T,
                                   mode, chunk(S0 - Sc, K))
            vor_disc = jnp.concatenate([vor_disc, rest], axis=1)
        vor_disc = jax.block_until_ready(vor_disc)
    raw = {
        "returns_discounted": ep_disc[:, :, 0],
        "returns_undiscounted": ep_undisc[:, :, 0],
        "vor_returns": vor_disc,
        "vor_continuing_returns": cont_disc,
    }
    if moments:
        with phase(4, "the critics' variance at the vor start states"):
            raw["vor_critic_states"] = jax.block_until_ready(
                _critic_states(trainer, runs.critics, runs.actors, vor_states, k_critic))
    raw = {k: np.asarray(v) for k, v in raw.items()}
    raw["seeds"] = seeds
    return raw


def evaluate_runs(trainer: Algorithm, runs: RunState, key, progress: Progress | None = None,
                  **settings) -> tuple[dict, dict[str, np.ndarray]]:
    """Evaluate S stacked runs: ``(summary, raw)``, eval.json's summary and the raw returns
    of eval_returns.npz (docs/eval-schema.md).

    ``settings`` are the fields of :class:`EvalSettings` (episodes, start_states,
    rollouts, continuing_steps, actions, max_batch); ``progress`` shows the simulations.
    """
    s = EvalSettings(**settings).validate(trainer.T)
    raw = simulate_returns(trainer, runs, key, s, progress)
    return summarise_returns(trainer, raw, s, key), raw

