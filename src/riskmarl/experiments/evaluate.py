"""Evaluation of trained policies: the metrics of docs/algorithm.md, "Metrics", for all seeds at once.

Usage::

    summary, raw = evaluate_runs(trainer, runs, jax.random.PRNGKey(0))
    write_eval(out_dir, summary, raw)     # eval.json + eval_returns.npz
    summary, raw = read_eval(out_dir)

``runs`` is the stacked ``RunState`` of S seeds (leading seed axis on every leaf, as
``Trainer.train_chunk`` keeps it); run s is seed ``cfg.seed + s``. The rollouts are
jitted and vmapped over seeds x start states x rollouts, processed in chunks of start
states (``lax.map``) so that at most ``max_batch`` rollouts are in flight.

What is simulated (returns are per agent, world order; R = sum_t gamma^t r_{t+1} with
r_{t+1} the reward after step t, gamma = ``cfg.gamma``, as in the critics' TD target):

- ``episodes`` independent 25-step episodes, each from its own random start state:
  ``return_mean``, ``return_var_total``, ``return_var_total_undiscounted``.
- ``start_states`` random start states s0, ``rollouts`` K rollouts from each with
  independent policy noise (``vor``, and its standard error ``vor_se`` over the start
  states). The first ``continuing_start_states`` of them run on to ``continuing_steps``
  physics steps, never reset (``KeepAway.physics_step``): the first 25 steps of such a
  rollout are its episode (``vor``); the whole rollout gives ``vor_continuing``. Both
  therefore come from the same rollouts, so their difference is measured with little noise.
- ``vor_critic``: ``Trainer.state_variance`` at the same start states as ``vor``
  (only for RC-MADDPG, whose variance critic it reads). It always uses the
  trainer's own K = ``cfg.variance_samples`` sampled joint actions, whatever
  ``actions`` is, because that is the estimate the multiplier sees in training (unless
  it trains with ``variance_estimate="rollout"``, whose Monte Carlo estimate is ``vor``).

Actions: ``"sample"`` (default, the stochastic policy: Gumbel-softmax samples, the reference's
evaluation, or the Gaussian head's mean plus its noise) or ``"argmax"`` (greedy, or the
Gaussian mean), as ``Trainer.rollout`` takes them.
A deterministic policy makes every rollout from a start state the same (the
environment has no noise), so ``vor`` is 0; ``vmap`` then computes them only once.

Variances use the unbiased estimator (ddof = 1) everywhere, so ``vor`` is unbiased for
E_s0[Var(R | s0)] and ``return_var_total`` for Var(R); by the law of total variance
E[vor] <= E[return_var_total]. Team figures (``adversaries`` = sum over the N
adversaries, ``good`` = sum over the M good agents) are the same statistics of the
team's summed return in each episode / rollout, not sums of per-agent statistics.

Randomness: seed s uses ``fold_in(key, cfg.seed + s)``; from it one split draws every
start state and one split a key per rollout, before the rollouts are chunked, so a
seed's numbers do not depend on how many seeds are evaluated together or on
``max_batch``. Nothing of the algorithm enters the key: with the same ``key``, MADDPG,
RC-MADDPG and a control of the same seed are evaluated from the same start states with the
same noise, so their comparison is paired.

``eval.json`` schema (lists of agents are in world order; ``null`` stands for NaN):

    {
      "settings": {"episodes": 1000, "start_states": 24000, "rollouts": 8,
                   "continuing_steps": 200, "continuing_start_states": 200,
                   "actions": "sample", "max_batch": 4096,
                   "gamma": 0.95, "episode_steps": 25, "variance_ddof": 1,
                   "critic_variance_samples": 4, "algo": "maddpg", "risk": "variance",
                   "cvar_alpha": 0.1,
                   "variance_critic": "second-moment", "bootstrap_at_time_limit": true,
                   "key": [0, 0], "n_seeds": 30},
      "seeds": [0, 1, ...],
      "agents": ["adversary_0", ..., "agent_0", ...],
      "teams": ["adversaries", "good"],
      "team_members": {"adversaries": [0, ..], "good": [N, ..]},   # agent indices
      "per_seed":      {metric: [[value per agent] per seed]},
      "per_seed_team": {metric: [[value per team] per seed]},
      "mean_ci": {metric: {"agents": [{"mean": m, "ci95": [lo, hi]} per agent],
                           "teams":  [{"mean": m, "ci95": [lo, hi]} per team]}},
      # only with moment critics (rc-maddpg):
      "vor_critic_compare_with": "vor_continuing" | "vor",
      # only for rc-maddpg (cfg.constrained); with risk "cvar", cvar_total >= delta instead:
      "delta": [delta per agent],
      "satisfied": [[vor <= delta per agent] per seed],
      "satisfied_95": [[vor + 1.645 vor_se <= delta per agent] per seed],
      "satisfied_mean": [mean over seeds of vor <= delta, per agent]
    }

Metrics (keys of ``per_seed`` / ``mean_ci``): ``return_mean``, ``return_var_total``,
``return_var_total_undiscounted``, ``vor``, ``vor_se``, ``vor_continuing``, ``cvar``,
``cvar_total``, ``cvar_total_se`` (at ``cfg.cvar_alpha``; agents and teams);
with moment critics also ``vor_critic`` and ``vor_critic_rel_error`` =
(vor_critic - reference) / reference with the reference named by
``vor_critic_compare_with`` (agents only: the critics estimate per-agent variances).
CIs are 95% percentile bootstraps of the mean across seeds (``riskmarl.stats``).

``eval_returns.npz`` (no pickled objects; ``np.load(..., allow_pickle=False)``):
``returns_discounted`` and ``returns_undiscounted`` (S, episodes, A),
``vor_returns`` (S, start_states, rollouts, A) and ``vor_continuing_returns``
(S, min(start_states, continuing_start_states), rollouts, A), both discounted, ``seeds`` (S,), and with moment critics ``vor_critic_states``
(S, start_states, A), the critics' estimate at each start state. Returns are in the
trainer's float dtype (float32; float64 under ``jax_enable_x64``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import pathlib
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos import RunState, Trainer
from riskmarl.algos.risk import VARIANCE_DDOF, monte_carlo_vor
from riskmarl.errors import ConfigError
from riskmarl.experiments.files import write_npz, write_text
from riskmarl.experiments.progress import Progress
from riskmarl.experiments.stats import bootstrap_ci, json_float

EVAL_JSON = "eval.json"
EVAL_NPZ = "eval_returns.npz"
TEAMS = ("adversaries", "good")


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
def _rollouts(trainer: Trainer, actors, states, keys, n_steps: int, mode: str, chunk: int):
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
def _draws(trainer: Trainer, episodes: int, start_states: int, rollouts: int, seed_keys):
    """Per seed: the start states of the episodes then of ``vor`` (S, E + S0), one key per
    episode then per ``vor`` rollout (S, E + S0 * K), and the critics' key (S,)."""

    def one_seed(seed_key):
        k_states, k_noise, k_critic = jax.random.split(seed_key, 3)
        states = jax.vmap(trainer.env.reset_state)(jax.random.split(k_states, episodes + start_states))
        return states, jax.random.split(k_noise, episodes + start_states * rollouts), k_critic

    return jax.vmap(one_seed)(seed_keys)


@functools.partial(jax.jit, static_argnums=(0,))
def _critic_states(trainer: Trainer, critics, actors, states, keys):
    """``Trainer.state_variance`` at each seed's start states: (S, n, A)."""

    def one_seed(critics, actors, states, key):
        obs = jax.vmap(trainer.env.observations)(states)
        return trainer.state_variance(critics, actors, obs, states.t, key).T

    return jax.vmap(one_seed)(critics, actors, states, keys)


# ---------------------------------------------------------------------- metrics
def team_returns(returns, n_adversaries: int):
    """Team returns (..., 2) from per-agent returns (..., A): [adversaries sum, good sum]."""
    returns = np.asarray(returns, np.float64)
    return np.stack([returns[..., :n_adversaries].sum(-1), returns[..., n_adversaries:].sum(-1)], axis=-1)


def return_mean(undiscounted):
    """Metrics: ``return_mean``: mean undiscounted episode return, (S, E, U) -> (S, U)."""
    return np.asarray(undiscounted, np.float64).mean(axis=1)


def return_var_total(returns):
    """Metrics: ``return_var_total`` (discounted returns) and ``return_var_total_undiscounted``
    (undiscounted): variance across the episodes, random start states included, (S, E, U) -> (S, U)."""
    return np.asarray(returns, np.float64).var(axis=1, ddof=VARIANCE_DDOF)


def vor(returns):
    """Metrics: ``vor`` (25-step returns) and ``vor_continuing`` (continuing returns):
    E_s0[Var(R | s0)], the per-start-state variance across the K rollouts averaged over
    the start states, (S, S0, K, U) -> (S, U)."""
    return monte_carlo_vor(np.asarray(returns, np.float64))


def vor_standard_error(returns):
    """Metrics: ``vor_se``: the standard error of ``vor`` over its start states, sd / sqrt(S0) of
    the per-state variances (the start states are independent draws, each with its own
    rollouts: the bootstrap over start states gives the same to O(1/S0)), (S, S0, K, U) -> (S, U)."""
    per_state = np.asarray(returns, np.float64).var(axis=-2, ddof=VARIANCE_DDOF)
    return per_state.std(axis=1, ddof=1) / np.sqrt(per_state.shape[1])


def vor_critic(critic_states):
    """Metrics: ``vor_critic``: the critics' Lambda_hat(s0) averaged over the ``vor`` start
    states, (S, S0, A) -> (S, A)."""
    return np.asarray(critic_states, np.float64).mean(axis=1)


def relative_error(estimate, reference):
    """(estimate - reference) / |reference|: how far ``vor_critic`` is from Monte Carlo."""
    reference = np.asarray(reference, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.asarray(estimate, np.float64) - reference) / np.abs(reference)


def empirical_cvar(returns, alpha: float, axis: int):
    """CVaR_alpha of the samples along ``axis``: the mean of their worst alpha-fraction, the
    sample at the fraction's edge weighted by the part of it inside (the Rockafellar-Uryasev
    value of the empirical distribution; below 1 / alpha samples, the worst one)."""
    x = np.sort(np.asarray(returns, np.float64), axis=axis)
    n = x.shape[axis]
    m = alpha * n
    w = np.clip(m - np.arange(n), 0.0, 1.0) / m
    return np.moveaxis(x, axis, -1) @ w


def cvar(returns, alpha: float):
    """Metrics: ``cvar``: CVaR_alpha conditional on the start state, the CVaR of the K rollouts
    from each start state averaged over the start states (like ``vor``), (S, S0, K, U) -> (S, U)."""
    return empirical_cvar(returns, alpha, axis=2).mean(axis=1)


def cvar_total(returns, alpha: float):
    """Metrics: ``cvar_total``: CVaR_alpha of the discounted returns of all episodes, random
    start states included (the constrained quantity), (S, E, U) -> (S, U)."""
    return empirical_cvar(returns, alpha, axis=1)


def cvar_total_se(returns, alpha: float):
    """Metrics: ``cvar_total_se``: the standard error of ``cvar_total``, sd((VaR - R)^+) / (alpha
    sqrt(E)) (the estimator's influence function; its derivative in VaR is 0 at the quantile),
    (S, E, U) -> (S, U)."""
    x = np.asarray(returns, np.float64)
    var_alpha = np.quantile(x, alpha, axis=1, keepdims=True)
    return np.maximum(var_alpha - x, 0.0).std(axis=1, ddof=1) / (alpha * np.sqrt(x.shape[1]))


def satisfied(values, delta, above: bool = False):
    """Metrics: ``satisfied``: the measure is within its bound per agent (the point comparison):
    vor <= delta, or cvar_total >= delta (``above``)."""
    return np.asarray(values) >= np.asarray(delta) if above else np.asarray(values) <= np.asarray(delta)


Z_95 = 1.6448536269514722  # one-sided 95% quantile of the standard normal


def satisfied_95(values, standard_error, delta, above: bool = False):
    """Metrics: ``satisfied_95``: the bound holds at 95% confidence, the one-sided confidence
    limit within it: vor + z_0.95 vor_se <= delta, or cvar_total - z_0.95 cvar_total_se >= delta
    (``above``; both are means of many independent terms, so normal)."""
    sign = -1.0 if above else 1.0
    return satisfied(np.asarray(values) + sign * Z_95 * np.asarray(standard_error), delta, above)


def evaluated(path) -> bool:
    """A finished evaluation: eval.json and its raw returns are both in ``path``."""
    return (pathlib.Path(path) / EVAL_JSON).exists() and (pathlib.Path(path) / EVAL_NPZ).exists()


# ---------------------------------------------------------------------- driver
def _n_seeds(runs: RunState, n_agents: int) -> int:
    shape = np.shape(runs.episode_return)
    if len(shape) != 2 or shape[1] != n_agents:
        raise ValueError(f"runs must be stacked over seeds (episode_return of shape (S, {n_agents})), got {shape}")
    return shape[0]


def simulate_returns(trainer: Trainer, runs: RunState, key, settings: EvalSettings,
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


def _nested(x) -> list:
    """Nested lists of JSON floats (None for NaN/inf) or bools."""
    x = np.asarray(x)
    if x.dtype == bool:
        return x.tolist()
    return [_nested(v) for v in x] if x.ndim else json_float(x)


def _key_list(key) -> list[int]:
    """The PRNG key's raw words (typed or legacy uint32 key), to record in the settings."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.asarray(key).ravel().tolist()


def _mean_ci(per_seed) -> list[dict]:
    """95% bootstrap CI across seeds of each column of (S, U)."""
    mean, lo, hi = bootstrap_ci(per_seed)
    return [{"mean": json_float(m), "ci95": [json_float(a), json_float(b)]} for m, a, b in zip(mean, lo, hi)]


def summarise_returns(trainer: Trainer, raw: dict[str, np.ndarray], settings: EvalSettings, key=None) -> dict:
    """The JSON summary (module docstring) from the raw returns of :func:`simulate_returns`."""
    c = trainer.cfg
    N = c.adversaries
    agents_and_teams = {}  # metric -> (per agent (S, A), per team (S, 2) or None)
    for name, fn, data in (
        ("return_mean", return_mean, "returns_undiscounted"),
        ("return_var_total", return_var_total, "returns_discounted"),
        ("return_var_total_undiscounted", return_var_total, "returns_undiscounted"),
        ("vor", vor, "vor_returns"),
        ("vor_se", vor_standard_error, "vor_returns"),
        ("vor_continuing", vor, "vor_continuing_returns"),
        ("cvar", functools.partial(cvar, alpha=c.cvar_alpha), "vor_returns"),
        ("cvar_total", functools.partial(cvar_total, alpha=c.cvar_alpha), "returns_discounted"),
        ("cvar_total_se", functools.partial(cvar_total_se, alpha=c.cvar_alpha), "returns_discounted"),
    ):
        agents_and_teams[name] = (fn(raw[data]), fn(team_returns(raw[data], N)))
    extra = {}
    if "vor_critic_states" in raw:
        reference = "vor_continuing" if c.bootstrap_at_time_limit else "vor"
        estimate = vor_critic(raw["vor_critic_states"])
        agents_and_teams["vor_critic"] = (estimate, None)
        agents_and_teams["vor_critic_rel_error"] = (relative_error(estimate, agents_and_teams[reference][0]), None)
        extra["vor_critic_compare_with"] = reference
    if c.constrained:
        delta = c.deltas()
        measure, se = ("cvar_total", "cvar_total_se") if c.cvar else ("vor", "vor_se")
        values = agents_and_teams[measure][0]
        extra["delta"] = _nested(delta)
        extra["satisfied"] = _nested(satisfied(values, delta, c.cvar))
        extra["satisfied_95"] = _nested(satisfied_95(values, agents_and_teams[se][0], delta, c.cvar))
        extra["satisfied_mean"] = _nested(satisfied(values.mean(axis=0), delta, c.cvar))

    summary = {
        "settings": {
            **dataclasses.asdict(settings),
            "gamma": c.gamma,
            "episode_steps": trainer.T,
            "variance_ddof": VARIANCE_DDOF,
            "critic_variance_samples": c.variance_samples,
            "algo": c.algo,
            "risk": c.risk,
            "cvar_alpha": c.cvar_alpha,
            "variance_critic": c.variance_critic,
            "bootstrap_at_time_limit": c.bootstrap_at_time_limit,
            "key": None if key is None else _key_list(key),
            "n_seeds": int(len(raw["seeds"])),
        },
        "seeds": [int(s) for s in raw["seeds"]],
        "agents": list(trainer.env.agent_names),
        "teams": list(TEAMS),
        "team_members": {"adversaries": list(range(N)), "good": list(range(N, c.n_agents))},
        "per_seed": {k: _nested(a) for k, (a, _) in agents_and_teams.items()},
        "per_seed_team": {k: _nested(t) for k, (_, t) in agents_and_teams.items() if t is not None},
        "mean_ci": {
            k: {"agents": _mean_ci(a)} | ({"teams": _mean_ci(t)} if t is not None else {})
            for k, (a, t) in agents_and_teams.items()
        },
        **extra,
    }
    return summary


def merge_summaries(parts: list[dict]) -> dict:
    """One summary over the seeds of several of one configuration (its seeds split between
    reproductions), as summarise_returns gives from their raw returns together: the per-seed
    figures and verdicts joined in order, the means and CIs taken over all the seeds."""
    first = parts[0]
    joined = lambda key: {k: [row for p in parts for row in p[key][k]] for k in first[key]}  # noqa: E731
    per_seed, per_team = joined("per_seed"), joined("per_seed_team")
    seeds = [s for p in parts for s in p["seeds"]]
    merged = {**first, "seeds": seeds, "settings": {**first["settings"], "n_seeds": len(seeds)},
              "per_seed": per_seed, "per_seed_team": per_team, "mean_ci": {
                  k: {"agents": _mean_ci(np.asarray(a, np.float64))}
                  | ({"teams": _mean_ci(np.asarray(per_team[k], np.float64))} if k in per_team else {})
                  for k, a in per_seed.items()},
              "wall": merged_wall([p.get("wall") for p in parts])}
    if "jobs" in first:
        merged["jobs"] = [j for p in parts for j in p["jobs"]]
    if "delta" in first:
        above = first["settings"]["risk"] == "cvar"
        values = np.asarray(per_seed["cvar_total" if above else "vor"], np.float64)
        merged |= {k: [row for p in parts for row in p[k]] for k in ("satisfied", "satisfied_95")}
        merged["satisfied_mean"] = _nested(satisfied(values.mean(axis=0), first["delta"], above))
    return merged


def merged_wall(walls: list[dict | None]) -> dict:
    """The ``wall`` of several runs' evaluations together: the seconds summed (None unless every
    one kept its own, as runs made before they were kept did not), and every machine."""
    total = lambda k: None if any(w is None or w[k] is None for w in walls) else sum(w[k] for w in walls)  # noqa: E731
    return {"train_seconds": total("train_seconds"), "eval_seconds": total("eval_seconds"),
            "machine": "; ".join(dict.fromkeys(w["machine"] for w in walls if w and w["machine"])) or None}


def evaluate_runs(trainer: Trainer, runs: RunState, key, progress: Progress | None = None,
                  **settings) -> tuple[dict, dict[str, np.ndarray]]:
    """Evaluate S stacked runs: ``(summary, raw)`` as described in the module docstring.

    ``settings`` are the fields of :class:`EvalSettings` (episodes, start_states,
    rollouts, continuing_steps, actions, max_batch); ``progress`` shows the simulations.
    """
    s = EvalSettings(**settings).validate(trainer.T)
    raw = simulate_returns(trainer, runs, key, s, progress)
    return summarise_returns(trainer, raw, s, key), raw


# ---------------------------------------------------------------------- files
def write_eval(out_dir, summary: dict, raw: dict[str, np.ndarray]) -> tuple[pathlib.Path, pathlib.Path]:
    """Write ``eval.json`` (strict JSON) and ``eval_returns.npz`` atomically; returns their paths."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(summary, indent=1, allow_nan=False)
    arrays = {k: np.asarray(v) for k, v in raw.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"raw[{k!r}] is an object array; eval_returns.npz holds numbers only")
    write_npz(out / EVAL_NPZ, arrays)  # eval.json last: its presence marks a finished evaluation
    write_text(out / EVAL_JSON, text)
    return out / EVAL_JSON, out / EVAL_NPZ


def read_eval(out_dir) -> tuple[dict, dict[str, np.ndarray]]:
    """``(summary, raw)`` as written by :func:`write_eval`."""
    out = pathlib.Path(out_dir)
    summary = json.loads((out / EVAL_JSON).read_text())
    with np.load(out / EVAL_NPZ, allow_pickle=False) as data:
        raw = {k: data[k] for k in data.files}
    return summary, raw
