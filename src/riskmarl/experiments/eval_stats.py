"""The statistics of an evaluation: the metrics of docs/algorithm.md, "Metrics", computed with
numpy from the raw returns that :mod:`riskmarl.experiments.evaluate` simulates, and the
``eval.json`` summary made of them (its schema: docs/eval-schema.md)."""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos.risk import VARIANCE_DDOF, monte_carlo_vor
from riskmarl.experiments.stats import bootstrap_ci, json_float

if TYPE_CHECKING:
    from riskmarl.algos import Algorithm

TEAMS = ("adversaries", "good")


def team_members(n_adversaries: int, n_agents: int) -> dict[str, list[int]]:
    """Every team's agents (world indices), of the ``TEAMS`` that have any: a task without
    adversaries (JaxMARL's simple_spread) has the good team alone."""
    members = dict(zip(TEAMS, (list(range(n_adversaries)), list(range(n_adversaries, n_agents)))))
    return {team: agents for team, agents in members.items() if agents}


def team_returns(returns, members: dict[str, list[int]]):
    """Team returns (..., T) from per-agent returns (..., A): each team's sum, ``members``' order."""
    returns = np.asarray(returns, np.float64)
    return np.stack([returns[..., agents].sum(-1) for agents in members.values()], axis=-1)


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


def json_nested(x) -> list:
    """Nested lists of JSON floats (None for NaN/inf) or bools."""
    x = np.asarray(x)
    if x.dtype == bool:
        return x.tolist()
    return [json_nested(v) for v in x] if x.ndim else json_float(x)


def _key_list(key) -> list[int]:
    """The PRNG key's raw words (typed or legacy uint32 key), to record in the settings."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return np.asarray(key).ravel().tolist()


def mean_ci(per_seed) -> list[dict]:
    """95% bootstrap CI across seeds of each column of (S, U)."""
    mean, lo, hi = bootstrap_ci(per_seed)
    return [{"mean": json_float(m), "ci95": [json_float(a), json_float(b)]} for m, a, b in zip(mean, lo, hi)]


def summarise_returns(trainer: Algorithm, raw: dict[str, np.ndarray], settings, key=None) -> dict:
    """The eval.json summary (docs/eval-schema.md) from the raw returns of
    :func:`riskmarl.experiments.evaluate.simulate_returns` simulated with ``settings`` (its
    ``EvalSettings``) and ``key``."""
    c = trainer.cfg
    teams = team_members(c.adversaries, c.n_agents)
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
        agents_and_teams[name] = (fn(raw[data]), fn(team_returns(raw[data], teams)))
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
        extra["delta"] = json_nested(delta)
        extra["satisfied"] = json_nested(satisfied(values, delta, c.cvar))
        extra["satisfied_95"] = json_nested(satisfied_95(values, agents_and_teams[se][0], delta, c.cvar))
        extra["satisfied_mean"] = json_nested(satisfied(values.mean(axis=0), delta, c.cvar))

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
        "teams": list(teams),
        "team_members": teams,
        "per_seed": {k: json_nested(a) for k, (a, _) in agents_and_teams.items()},
        "per_seed_team": {k: json_nested(t) for k, (_, t) in agents_and_teams.items() if t is not None},
        "mean_ci": {
            k: {"agents": mean_ci(a)} | ({"teams": mean_ci(t)} if t is not None else {})
            for k, (a, t) in agents_and_teams.items()
        },
        **extra,
    }
    return summary
