"""The CVaR constraint (docs/algorithm.md, "CVaR"): the learned VaR variable nu and the
Rockafellar-Uryasev estimate on a return distribution known exactly, the augmented state's
penalised critic target, the empirical CVaR metrics, and a run through the trainer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.stats

import jax
import jax.numpy as jnp

from riskmarl.algos import Config, Trainer, risk
from riskmarl.errors import ConfigError
from riskmarl.experiments.eval_stats import cvar, cvar_total, cvar_total_se, empirical_cvar, satisfied, satisfied_95

ALPHA = 0.1
MU, SIGMA = -5.0, 2.0  # R ~ Normal(MU, SIGMA): VaR and CVaR in closed form
Z = scipy.stats.norm.ppf(ALPHA)
TRUE_VAR = MU + SIGMA * Z
TRUE_CVAR = MU - SIGMA * scipy.stats.norm.pdf(Z) / ALPHA


def learn_nu(step_fn, n_steps: int = 4000, batch: int = 128, lr: float = 0.01):
    """nu from 0 by ``step_fn`` on fresh batches of the known distribution, and the
    Rockafellar-Uryasev CVaR estimate at it on a large independent sample."""
    def body(nu, key):
        returns = MU + SIGMA * jax.random.normal(key, (batch, 1))
        return step_fn(nu, returns, ALPHA, lr), None

    nu, _ = jax.lax.scan(body, jnp.zeros((1,)), jax.random.split(jax.random.PRNGKey(0), n_steps))
    sample = MU + SIGMA * jax.random.normal(jax.random.PRNGKey(1), (200_000, 1))
    return float(nu[0]), float(risk.cvar_rockafellar_uryasev(nu, sample, ALPHA)[0])


def _step_without_alpha(nu, returns, alpha, step):  # alpha dropped (= 1): the step never falls, nu climbs
    return risk.var_step(nu, returns, 1.0, step)


def _step_descending(nu, returns, alpha, step):  # a minimisation of the RU objective
    return risk.var_step(nu, returns, alpha, -step)


def test_learned_nu_is_the_var_and_its_estimate_the_cvar_of_a_known_distribution():
    nu, estimate = learn_nu(risk.var_step)
    assert abs(nu - TRUE_VAR) <= 0.1 * abs(TRUE_VAR), (nu, TRUE_VAR)
    assert abs(estimate - TRUE_CVAR) <= 0.1 * abs(TRUE_CVAR), (estimate, TRUE_CVAR)
    # the estimate at the learned nu is as good as at the exact VaR (its maximum over nu)
    assert abs(nu - TRUE_VAR) <= 0.02 * abs(TRUE_VAR) and abs(estimate - TRUE_CVAR) <= 0.02 * abs(TRUE_CVAR)


@pytest.mark.parametrize("broken", [_step_without_alpha, _step_descending])
def test_a_broken_nu_update_misses_the_var(broken):
    nu, estimate = learn_nu(broken)
    assert not (abs(nu - TRUE_VAR) <= 0.1 * abs(TRUE_VAR) and abs(estimate - TRUE_CVAR) <= 0.1 * abs(TRUE_CVAR))


def test_rockafellar_uryasev_is_maximal_at_the_var():
    sample = MU + SIGMA * jax.random.normal(jax.random.PRNGKey(2), (100_000, 1))
    at = lambda nu: float(risk.cvar_rockafellar_uryasev(jnp.array([nu]), sample, ALPHA)[0])  # noqa: E731
    assert at(TRUE_VAR) > max(at(TRUE_VAR - 1.0), at(TRUE_VAR + 1.0), at(MU))


def test_augmented_state_target_telescopes_to_the_lagrangian_return():
    """Backward through an episode with the trainer's bookkeeping (the return so far, then
    s_t = shortfall_state), the penalised critic's targets give, from s_0 = nu, exactly
    R - (lambda / alpha) (nu - R)^+; the terminal penalty bites only below nu."""
    gamma, T, lam = 0.95, 25, 3.0
    rng = np.random.default_rng(0)
    for nu in (-4.0, 4.0):
        r = rng.normal(0.0, 1.0, T)
        so_far = np.concatenate([[0.0], np.cumsum(gamma ** np.arange(T) * r)])  # before each step
        R = so_far[-1]
        q_next = 0.0
        for t in reversed(range(T)):
            s_next = risk.shortfall_state(nu, so_far[t + 1], t + 1, gamma)
            q_next = float(risk.cvar_penalised_target(r[t], q_next, s_next, lam, ALPHA, gamma, t + 1 == T))
        assert risk.shortfall_state(nu, 0.0, 0, gamma) == nu
        np.testing.assert_allclose(q_next, R - lam / ALPHA * max(nu - R, 0.0), rtol=1e-6, atol=1e-6)


def test_empirical_cvar_is_the_mean_of_the_worst_fraction():
    x = np.arange(1.0, 11.0)[::-1].copy()  # order does not matter
    assert empirical_cvar(x, 0.25, axis=0) == pytest.approx((1 + 2 + 0.5 * 3) / 2.5)
    assert empirical_cvar(x, 0.05, axis=0) == pytest.approx(1.0)  # fewer than 1 / alpha samples: the worst
    assert empirical_cvar(x, 1.0, axis=0) == pytest.approx(x.mean())
    returns = np.random.default_rng(1).normal(MU, SIGMA, (2, 20_000, 3))
    np.testing.assert_allclose(cvar_total(returns, ALPHA), TRUE_CVAR, rtol=0.02)
    per_state = returns.reshape(2, 200, 100, 3)
    np.testing.assert_allclose(cvar(per_state, ALPHA), empirical_cvar(per_state, ALPHA, axis=2).mean(1))


def test_cvar_standard_error_matches_the_spread_over_repeats():
    rng = np.random.default_rng(2)
    repeats = rng.normal(MU, SIGMA, (400, 1000, 1))
    spread = cvar_total(repeats, ALPHA)[:, 0].std(ddof=1)
    se = cvar_total_se(repeats, ALPHA)[:, 0].mean()
    assert se == pytest.approx(spread, rel=0.15)


def test_cvar_bound_is_satisfied_from_above():
    values, se, delta = np.array([-3.0, -3.0, -5.0]), np.array([0.1, 1.0, 0.1]), -3.5
    assert satisfied(values, delta, above=True).tolist() == [True, True, False]
    assert satisfied_95(values, se, delta, above=True).tolist() == [True, False, False]


@pytest.mark.parametrize("kwargs, message", [
    (dict(algo="rc-maddpg", risk="cvar", delta=(-1.0,), constraint="actor"), "acts through its penalised critic"),
    (dict(algo="rc-maddpg", risk="cvar", delta=(-1.0,), cvar_alpha=0.0), "--cvar-alpha must be in"),
    (dict(algo="rc-maddpg", risk="cvar", delta=(-1.0,), lr_nu=0.0), "--lr-nu must be > 0"),
    (dict(algo="rc-maddpg", risk="cvaR", delta=(-1.0,)), "unknown --risk"),
])
def test_cvar_configuration_errors(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        Config(**kwargs).validate()


def test_trainer_learns_nu_and_the_cvar_of_its_own_policies():
    """In the trainer, with the actors untouched, nu goes to the VaR and the multiplier's
    estimate to the CVaR of the policies' returns from fresh start states (a large Monte Carlo
    sample as the reference); below the bound the multiplier rises."""
    cfg = Config(algo="rc-maddpg", risk="cvar", method="literal", delta=(0.0,), hidden=16, buffer_size=100,
                 warmup=100, rollout_states=16, rollout_samples=8, lr_nu=0.05)
    tr = Trainer(cfg)
    run = jax.jit(tr.init)(0)

    def body(run, _):
        key, k = jax.random.split(run.key)
        run, metrics = tr.multiplier_step(run, k)
        return dataclasses.replace(run, key=key, n_updates=run.n_updates + 1), metrics["risk_s0"]

    run, estimates = jax.jit(lambda r: jax.lax.scan(body, r, None, length=1500))(run)
    returns = np.asarray(jax.jit(tr.rollout_returns, static_argnums=(2, 3))(
        run.actors, jax.random.PRNGKey(9), 4000, 8)[0]).reshape(-1, cfg.n_agents)
    true_var = np.quantile(returns, ALPHA, axis=0)
    true_cvar = empirical_cvar(returns, ALPHA, axis=0)
    np.testing.assert_allclose(np.asarray(run.risk.measure), true_var, rtol=0.1)
    np.testing.assert_allclose(np.asarray(estimates[-300:]).mean(0), true_cvar, rtol=0.1)
    assert np.all(true_cvar < 0) and np.all(np.asarray(run.risk.lam) > 0)  # the bound 0 is violated


def test_checkpoint_keeps_the_returns_so_far(tmp_path):
    """The replay's returns so far (CVaR's augmented state) survive a checkpoint of a partly
    filled buffer, as the states and actions do, and are the episodes' discounted returns."""
    from riskmarl.experiments.run import _save_checkpoint, load_checkpoint

    cfg = Config(algo="rc-maddpg", risk="cvar", delta=(-3.0,), hidden=16, buffer_size=500, warmup=100, seeds=2)
    tr = Trainer(cfg)
    collect = jax.jit(jax.vmap(tr.collect), compiler_options={"xla_backend_optimization_level": 0,
                                                              "xla_cpu_use_fusion_emitters": False})
    runs = jax.jit(jax.vmap(tr.init))(jnp.arange(2))
    for _ in range(2):
        runs, _ = collect(runs)
    _save_checkpoint(tmp_path, runs, 200)
    loaded, frame = load_checkpoint(tmp_path, tr)
    assert frame == 200
    for a, b in zip(jax.tree_util.tree_leaves(runs), jax.tree_util.tree_leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    so_far = np.asarray(runs.replay.tracked)[0, :25]  # the first episode of seed 0
    states = jax.tree_util.tree_map(lambda x: x[0, :25], runs.replay.states)
    after = jax.vmap(tr.env.physics_step)(states, runs.replay.actions[0, :25])
    r = np.asarray(jax.vmap(tr.env.rewards)(after))
    np.testing.assert_allclose(so_far[1:], np.cumsum(cfg.gamma ** np.arange(24)[:, None] * r[:24], axis=0), rtol=1e-5)
    assert np.all(so_far[0] == 0)
