"""The risk part of RC-MADDPG (docs/algorithm.md, "RC-MADDPG"): moment critics, variance, multiplier.

1. The second-moment TD target (Sobel 1982) learns the true variance of return on a
   small MDP whose moments are solved exactly; broken targets do not (the test has teeth).
2. The Lagrange multiplier: projected gradient ascent, and ``multipliers.Lagrange``'s rules,
   margin, delay and schedule.
3. The same through the trainer (tiny rc-maddpg runs), the methods' settings and
   Config.validate's errors.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import scipy.stats
import pytest

import jax
import jax.numpy as jnp

from riskmarl.algos import actor_terms, multipliers, risk
from riskmarl.algos import Config, Trainer
from riskmarl.algos.config import METHOD_FIELDS
from riskmarl.algos.constraint import RiskState
from riskmarl.algos.methods import METHODS
from riskmarl.errors import ConfigError

GAMMA = 0.95

# ====================================================================================
# 1. A small MDP with exactly known moments of the discounted return
# ====================================================================================

N_S, N_A = 5, 2  # non-terminal states 0..4; state N_S is terminal and absorbing
TERMINAL = N_S
# Table entries at the terminal state: garbage, so a target that bootstraps through a
# terminal transition (ignores ``mask``) is caught.
TERMINAL_Q, TERMINAL_W = 50.0, 1e3


@dataclasses.dataclass(frozen=True)
class MDP:
    """P[s, a, s'] (s' may be terminal), rewards r(s, a, s') ~ N(mu, sigma^2).

    The policy is uniform over the N_A actions, so a state's value is the plain mean
    over actions and risk.variance_of_return over the action axis is exact.
    """

    P: np.ndarray  # (N_S, N_A, N_S + 1)
    mu: np.ndarray  # (N_S, N_A, N_S + 1)
    sigma: np.ndarray  # (N_S, N_A, N_S + 1)


def make_mdp(seed: int = 0) -> MDP:
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(N_S + 1), size=(N_S, N_A))
    P[..., TERMINAL] += 0.15  # episodes end (mean length ~4-5 steps)
    P /= P.sum(-1, keepdims=True)
    mu = rng.uniform(-1.0, 2.0, P.shape)  # mostly positive: the cross term 2 gamma r V' matters
    sigma = rng.uniform(0.2, 1.5, P.shape)  # stochastic rewards
    return MDP(P, mu, sigma)


def exact_moments(m: MDP):
    """Q, W = E[R | s, a], E[R^2 | s, a] and V, U of the states, by linear solves.

    Q(s,a) = sum_s' P (mu + gamma V(s')),                 V(s) = mean_a Q(s, a)
    W(s,a) = sum_s' P (E[r^2] + 2 gamma mu V(s') + gamma^2 U(s')),  U(s) = mean_a W(s, a)
    (Sobel 1982; r given (s, a, s') is independent of the return from s'.)
    """
    SA = N_S * N_A
    P_next = m.P[..., :N_S].reshape(SA, N_S)  # to non-terminal states only
    Pi = np.kron(np.eye(N_S), np.full((1, N_A), 1.0 / N_A))  # (N_S, SA) uniform policy
    M = P_next @ Pi
    Q = np.linalg.solve(np.eye(SA) - GAMMA * M, (m.P * m.mu).sum(-1).reshape(SA))
    V = Pi @ Q
    V_ext = np.append(V, 0.0)  # V(terminal) = 0
    r2 = m.mu**2 + m.sigma**2
    W = np.linalg.solve(np.eye(SA) - GAMMA**2 * M, (m.P * (r2 + 2 * GAMMA * m.mu * V_ext)).sum(-1).reshape(SA))
    U = Pi @ W
    return Q.reshape(N_S, N_A), W.reshape(N_S, N_A), V, U


def monte_carlo_returns(m: MDP, n: int, seed: int, max_steps: int = 400) -> np.ndarray:
    """Discounted returns of n episodes from each start state, (N_S, n)."""
    rng = np.random.default_rng(seed)
    cum = m.P.cumsum(-1)
    out = np.zeros((N_S, n))
    for s0 in range(N_S):
        s = np.full(n, s0)
        G, disc, alive = np.zeros(n), np.ones(n), np.ones(n, bool)
        for _ in range(max_steps):
            a = rng.integers(0, N_A, n)
            s_next = np.minimum((rng.random(n)[:, None] > cum[s, a]).sum(-1), TERMINAL)
            r = m.mu[s, a, s_next] + m.sigma[s, a, s_next] * rng.standard_normal(n)
            G += np.where(alive, disc * r, 0.0)
            disc *= GAMMA
            alive &= s_next != TERMINAL
            if not alive.any():
                break
            s = np.where(alive, s_next, 0)
        assert not alive.any()
        out[s0] = G
    return out


# Second-moment targets: the project's and deliberately broken ones (for the teeth test).
def w_target_no_cross_term(r, q_next, w_next, gamma, mask):
    return r**2 + mask * gamma**2 * w_next


def w_target_gamma_not_squared(r, q_next, w_next, gamma, mask):
    return r**2 + mask * (2.0 * gamma * r * q_next + gamma * w_next)


def w_target_ignores_mask(r, q_next, w_next, gamma, mask):
    return r**2 + 2.0 * gamma * r * q_next + gamma**2 * w_next


W_TARGETS = {
    "project": risk.second_moment_target,
    "no_cross_term": w_target_no_cross_term,
    "gamma_not_squared": w_target_gamma_not_squared,
    "ignores_mask": w_target_ignores_mask,
}


@functools.partial(jax.jit, static_argnames=("names", "n_iter", "batch"))
def td_moments(key, P, mu, sigma, names, n_iter: int, batch: int):
    """Tabular TD of Q and W from sampled transitions, one table pair per W target.

    Every iteration samples ``batch`` transitions (s', r, a' ~ policy) from every (s, a);
    all target variants see the same samples. Targets use the current tables
    (semi-gradient TD); step size a_n = 1 / (1 + n / 50) (Robbins-Monro).
    """
    f32 = jnp.float32
    cum = jnp.asarray(np.cumsum(P, -1)[..., :-1], f32)  # inverse-CDF sampling of s'
    mu, sigma = jnp.asarray(mu, f32), jnp.asarray(sigma, f32)
    s_idx, a_idx = jnp.arange(N_S)[:, None, None], jnp.arange(N_A)[None, :, None]
    nv = len(names)
    Q0 = jnp.zeros((nv, N_S + 1, N_A), f32).at[:, TERMINAL].set(TERMINAL_Q)
    W0 = jnp.zeros((nv, N_S + 1, N_A), f32).at[:, TERMINAL].set(TERMINAL_W)

    def step(carry, x):
        Q, W = carry
        k, n = x
        k1, k2, k3 = jax.random.split(k, 3)
        u = jax.random.uniform(k1, (N_S, N_A, batch), f32)
        s_next = jnp.sum(u[..., None] > cum[:, :, None, :], axis=-1)  # (N_S, N_A, batch)
        r = mu[s_idx, a_idx, s_next] + sigma[s_idx, a_idx, s_next] * jax.random.normal(k2, u.shape, f32)
        a_next = jax.random.randint(k3, u.shape, 0, N_A)
        mask = (s_next != TERMINAL).astype(f32)
        alpha = 1.0 / (1.0 + n / 50.0)
        Qs, Ws = [], []
        for i, name in enumerate(names):
            q_next, w_next = Q[i][s_next, a_next], W[i][s_next, a_next]
            y_q = risk.q_target(r, q_next, GAMMA, mask)
            y_w = W_TARGETS[name](r, q_next, w_next, GAMMA, mask)
            Qs.append(Q[i].at[:N_S].add(alpha * (y_q.mean(-1) - Q[i][:N_S])))
            Ws.append(W[i].at[:N_S].add(alpha * (y_w.mean(-1) - W[i][:N_S])))
        return (jnp.stack(Qs), jnp.stack(Ws)), None

    xs = (jax.random.split(key, n_iter), jnp.arange(n_iter, dtype=f32))
    (Q, W), _ = jax.lax.scan(step, (Q0, W0), xs)
    return Q[:, :N_S], W[:, :N_S]


@pytest.fixture(scope="module")
def mdp():
    m = make_mdp(0)
    return m, exact_moments(m)


@pytest.fixture(scope="module")
def learned(mdp):
    """{target name: (Q, W)} learned by TD on the same sampled transitions."""
    m, _ = mdp
    names = tuple(W_TARGETS)
    Q, W = td_moments(jax.random.PRNGKey(0), m.P, m.mu, m.sigma, names, n_iter=2000, batch=128)
    return {name: (np.asarray(Q[i]), np.asarray(W[i])) for i, name in enumerate(names)}


def _state_variance(Q, W):
    """Var(s) = mean_a W(s,a) - (mean_a Q(s,a))^2: sampled actions on axis 0."""
    return np.asarray(risk.variance_of_return(jnp.asarray(W.T), jnp.asarray(Q.T)))


def _pair_variance(Q, W):
    """Var(s,a) = W(s,a) - Q(s,a)^2 with a singleton sample axis."""
    return np.asarray(risk.variance_of_return(jnp.asarray(W)[None], jnp.asarray(Q)[None]))


def test_exact_moments_match_monte_carlo(mdp):
    """Sanity check of the linear solve: mean and variance of sampled returns."""
    m, (Q, W, V, U) = mdp
    var = U - V**2
    assert np.all(var > 1.0)  # a problem with real, state-dependent risk
    assert var.max() / var.min() > 1.2
    n = 30_000
    G = monte_carlo_returns(m, n, seed=1)
    mean, sample_var = G.mean(1), G.var(1, ddof=1)
    se_mean = G.std(1) / np.sqrt(n)
    fourth = np.mean((G - mean[:, None]) ** 4, axis=1)
    se_var = np.sqrt((fourth - sample_var**2) / n)
    assert np.all(np.abs(mean - V) < 5 * se_mean), (mean, V)
    assert np.all(np.abs(sample_var - var) < 5 * se_var), (sample_var, var)
    assert np.all(np.abs(sample_var / var - 1) < 0.05), (sample_var, var)


def test_second_moment_critic_learns_exact_variance(mdp, learned):
    """TD with risk.q_target / risk.second_moment_target: W - V^2 is the variance of return."""
    _, (Q, W, V, U) = mdp
    Ql, Wl = learned["project"]
    np.testing.assert_allclose(Ql, Q, rtol=0.05)
    np.testing.assert_allclose(Wl, W, rtol=0.05)
    var_s, var_s_learned = U - V**2, _state_variance(Ql, Wl)
    rel = np.abs(var_s_learned / var_s - 1)
    assert rel.max() < 0.10, f"state variance relative error {rel.round(3)}"
    var_sa, var_sa_learned = W - Q**2, _pair_variance(Ql, Wl)
    rel = np.abs(var_sa_learned / var_sa - 1)
    assert rel.max() < 0.10, f"(s, a) variance relative error {rel.round(3)}"


@pytest.mark.parametrize("name", [n for n in W_TARGETS if n != "project"])
def test_broken_second_moment_target_is_caught(mdp, learned, name):
    """The same procedure with a wrong W target misses the variance by > 10% somewhere."""
    _, (Q, W, V, U) = mdp
    Ql, Wl = learned[name]
    rel = np.abs(_state_variance(Ql, Wl) / (U - V**2) - 1)
    assert rel.max() > 0.10, f"{name}: a broken target went unnoticed, errors {rel.round(3)}"


@functools.partial(jax.jit, static_argnames=("n_iter", "batch"))
def td_direct_variance(key, P, mu, sigma, n_iter: int, batch: int):
    """Tabular TD of Q and of Var[R | s, a] with risk.direct_variance_target (same sampling
    and step sizes as td_moments)."""
    f32 = jnp.float32
    cum = jnp.asarray(np.cumsum(P, -1)[..., :-1], f32)
    mu, sigma = jnp.asarray(mu, f32), jnp.asarray(sigma, f32)
    s_idx, a_idx = jnp.arange(N_S)[:, None, None], jnp.arange(N_A)[None, :, None]
    Q0 = jnp.zeros((N_S + 1, N_A), f32).at[TERMINAL].set(TERMINAL_Q)
    V0 = jnp.zeros((N_S + 1, N_A), f32).at[TERMINAL].set(TERMINAL_W)

    def step(carry, x):
        Q, Var = carry
        k, n = x
        k1, k2, k3 = jax.random.split(k, 3)
        u = jax.random.uniform(k1, (N_S, N_A, batch), f32)
        s_next = jnp.sum(u[..., None] > cum[:, :, None, :], axis=-1)
        r = mu[s_idx, a_idx, s_next] + sigma[s_idx, a_idx, s_next] * jax.random.normal(k2, u.shape, f32)
        a_next = jax.random.randint(k3, u.shape, 0, N_A)
        mask = (s_next != TERMINAL).astype(f32)
        alpha = 1.0 / (1.0 + n / 50.0)
        q_now = Q[:N_S][:, :, None]
        y_q = risk.q_target(r, Q[s_next, a_next], GAMMA, mask)
        y_v = risk.direct_variance_target(r, q_now, Q[s_next, a_next], Var[s_next, a_next], GAMMA, mask)
        Q = Q.at[:N_S].add(alpha * (y_q.mean(-1) - Q[:N_S]))
        Var = Var.at[:N_S].add(alpha * (y_v.mean(-1) - Var[:N_S]))
        return (Q, Var), None

    xs = (jax.random.split(key, n_iter), jnp.arange(n_iter, dtype=f32))
    (Q, Var), _ = jax.lax.scan(step, (Q0, V0), xs)
    return Q[:N_S], Var[:N_S]


def test_direct_variance_critic_learns_exact_variance(mdp):
    """The option beyond the paper: TD on the squared TD error learns Var[R | s, a] and,
    with the variance of Q over actions, the state's variance of return."""
    m, (Q, W, V, U) = mdp
    Ql, Varl = (np.asarray(x) for x in td_direct_variance(jax.random.PRNGKey(0), m.P, m.mu, m.sigma, 2000, 128))
    rel_sa = np.abs(Varl / (W - Q**2) - 1)
    assert rel_sa.max() < 0.10, f"(s, a) variance relative error {rel_sa.round(3)}"
    state = np.asarray(risk.direct_state_variance(jnp.asarray(Varl.T), jnp.asarray(Ql.T)))
    rel = np.abs(state / (U - V**2) - 1)
    assert rel.max() < 0.10, f"state variance relative error {rel.round(3)}"
    # and it is not the second moment: reading it as W would be far off
    assert np.abs(_state_variance(Ql, Varl) / (U - V**2) - 1).max() > 0.10


def test_moment_equations_elementwise():
    """The equations of risk.py, one by one, on (agents, batch) arrays."""
    rng = np.random.default_rng(3)
    r, q, w = (rng.normal(size=(2, 7)).astype(np.float32) for _ in range(3))
    mask = (rng.random(7) > 0.5).astype(np.float32)
    g = 0.9
    np.testing.assert_allclose(risk.q_target(r, q, g, mask), r + g * mask * q, rtol=1e-6)
    np.testing.assert_allclose(
        risk.second_moment_target(r, q, w, g, mask), r**2 + mask * (2 * g * r * q + g**2 * w), rtol=1e-5, atol=1e-6
    )
    # at a true terminal state there is no bootstrap: y = r, y^W = r^2
    zero = np.zeros(7, np.float32)
    np.testing.assert_array_equal(risk.q_target(r, q, g, zero), r)
    np.testing.assert_allclose(risk.second_moment_target(r, q, w, g, zero), r**2, rtol=1e-6)
    # K sampled joint actions on axis 0; not clamped (negative while critics learn)
    wk, qk = rng.normal(size=(4, 2, 7)), rng.normal(size=(4, 2, 7)) + 3.0
    var = np.asarray(risk.variance_of_return(wk, qk))
    np.testing.assert_allclose(var, wk.mean(0) - qk.mean(0) ** 2, rtol=1e-6)
    assert var.shape == (2, 7) and np.all(var < 0)
    lam = np.float32(0.3)
    np.testing.assert_allclose(risk.penalised_reward(r, lam, w, 0.5), r - lam * (w - 0.5), rtol=1e-6)
    np.testing.assert_array_equal(risk.penalised_reward(r, 0.0, w, 0.5), r)
    np.testing.assert_allclose(risk.mean_variance_actor_loss(q, w - q**2, lam), -q + lam * (w - q**2), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(risk.mean_variance_actor_loss(q, w, 0.0), -q)


# ====================================================================================
# 2. The Lagrange multiplier
# ====================================================================================

_lagrange = jax.jit(risk.lagrange_update)


def _lagrange_run(lam0, estimates, delta, step, lam_max):
    lam, out = jnp.asarray(lam0, jnp.float32), []
    for v in estimates:
        lam = _lagrange(lam, jnp.float32(v), jnp.float32(delta), jnp.float32(step), jnp.float32(lam_max))
        out.append(float(lam))
    return np.array(out)


def test_lagrange_satisfied_constraint_keeps_lambda_zero():
    rng = np.random.default_rng(0)
    est = rng.uniform(-2.0, 0.99, 500)  # always below delta = 1 (negative estimates too)
    lams = _lagrange_run(0.0, est, 1.0, 0.1, 100.0)
    assert np.all(lams == 0.0)


def test_lagrange_violated_constraint_raises_lambda_by_step_times_excess():
    rng = np.random.default_rng(1)
    est = rng.uniform(1.5, 3.0, 200)
    step, delta = 1e-2, 1.0
    lams = _lagrange_run(0.0, est, delta, step, 100.0)
    inc = np.diff(np.concatenate([[0.0], lams]))
    assert np.all(inc > 0)
    np.testing.assert_allclose(inc, step * (est - delta), rtol=1e-3)


def test_lagrange_projection_onto_0_lambda_max():
    # clipped exactly at lambda_max, and stays there while violated
    lams = _lagrange_run(0.0, np.full(50, 2.0), 1.0, 0.3, 1.0)
    np.testing.assert_allclose(lams[:3], [0.3, 0.6, 0.9], rtol=1e-6)
    assert np.all(lams[3:] == np.float32(1.0)) and lams.max() == np.float32(1.0)
    # from lambda_max, a satisfied constraint brings it down to exactly 0, never below
    lams = _lagrange_run(1.0, np.full(50, 0.0), 1.0, 0.3, 1.0)
    np.testing.assert_allclose(lams[:3], [0.7, 0.4, 0.1], rtol=1e-5)
    assert np.all(lams[3:] == 0.0) and lams.min() == 0.0
    # one jump far beyond either end is projected, per agent
    lam = risk.lagrange_update(jnp.array([0.5, 0.5, 0.5]), jnp.array([1e4, -1e4, 1.0]), 1.0, 1.0, 2.0)
    np.testing.assert_array_equal(np.asarray(lam), np.float32([2.0, 0.0, 0.5]))


def test_lagrange_zero_step_keeps_lambda_constant():
    est = np.random.default_rng(2).uniform(-5, 5, 100)
    assert np.all(_lagrange_run(0.37, est, 1.0, 0.0, 1.0) == np.float32(0.37))


def test_relative_violation_is_bounded_and_scale_free():
    v = jnp.array([0.0, 0.5, 1.0, 1.5, 3.0, 0.0, 0.2, 0.03, 0.0009])
    d = jnp.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.01, 0.001])
    want = np.array([-1.0, -0.5, 0.0, 0.5, 1.0, 0.0, 1.0, 1.0, -0.1])
    np.testing.assert_allclose(np.asarray(risk.relative_violation(v, d)), want, rtol=1e-5, atol=1e-7)


def _lagrange_rule(**options):
    """``multipliers.Lagrange`` of a 2-agent rc-maddpg configuration: the literal method's
    settings (gradient ascent, no margin, EMA or delay) with ``options``."""
    return multipliers.Lagrange(Config(algo="rc-maddpg", method="literal", delta=(1.0,), **options).validate())


def _lagrange_steps(rule, lam0, measures, bound, start: int = 0):
    """``rule.step`` over the measures (T, A) from update ``start``: lambdas and smoothed (T, A)."""
    lam, smoothed, out = jnp.asarray(lam0, jnp.float32), jnp.zeros(np.shape(measures)[1], jnp.float32), []
    for n, m in enumerate(measures, start):
        lam, smoothed = rule.step(lam, smoothed, jnp.asarray(m, jnp.float32), jnp.asarray(bound, jnp.float32),
                                  jnp.int32(n))
        out.append((np.asarray(lam), np.asarray(smoothed)))
    return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])


def test_lagrange_gradient_rule_is_algorithm_1_on_the_seeded_ema():
    """``gradient``: lambda + lr (smoothed - bound), projected; the EMA starts at the first measure."""
    rng = np.random.default_rng(6)
    measures, bound = rng.uniform(0.0, 3.0, (20, 2)), np.array([1.0, 2.0])
    lams, smoothed = _lagrange_steps(_lagrange_rule(lr_lambda=0.1, variance_ema=0.3, lambda_max=1.0),
                                     [0.5, 0.5], measures, bound)
    lam, avg = np.float32([0.5, 0.5]), measures[0]
    for k, m in enumerate(measures):
        avg = m if k == 0 else 0.7 * avg + 0.3 * m
        lam = np.clip(lam + 0.1 * (avg - bound), 0.0, 1.0)
        np.testing.assert_allclose(smoothed[k], avg, rtol=1e-5)
        np.testing.assert_allclose(lams[k], lam, rtol=1e-5, atol=1e-7)
    assert np.any((lams > 0) & (lams < 1)), "not only projected values"


def test_lagrange_normalised_rule_moves_at_most_its_step_whatever_the_scale():
    """``normalised``: |lambda_n+1 - lambda_n| <= lr for violations of any size and sign, exactly lr
    (up) where the measure is over twice its bound and (down) at zero; ``gradient`` on the same
    measures moves lambda far more."""
    rng = np.random.default_rng(7)
    measures = np.exp(rng.uniform(-8, 8, (200, 3)))  # from 3e-4 to 3e3 times the bound
    measures[:20] = [[3.0, 0.0, 1e4]] * 20
    bound = np.array([1.0, 1.0, 1e-3])
    lr = 0.05
    lams, _ = _lagrange_steps(_lagrange_rule(multiplier="normalised", lr_lambda=lr, lambda_max=1e3),
                              [5.0, 5.0, 5.0], measures, bound)
    moves = np.diff(np.concatenate([[[5.0] * 3], lams]), axis=0)
    assert np.all(np.abs(moves) <= lr * (1 + 1e-5))
    np.testing.assert_allclose(moves[:20], [[lr, -lr, lr]] * 20, rtol=1e-4)
    assert np.abs(moves).max() > 0.9 * lr
    grad, _ = _lagrange_steps(_lagrange_rule(multiplier="gradient", lr_lambda=lr, lambda_max=1e3),
                              [5.0, 5.0, 5.0], measures[:20], bound)
    assert (grad[0, 2] - 5.0) / lr > 1000  # the violation's scale: 10,000 times the step at once


def test_lagrange_margin_tightens_the_bound():
    """``margin`` m: the rule aims at bound - m |bound|, for the variance's bound (1 - m) delta and
    for CVaR's negated bound -delta that is CVaR >= delta + m |delta|, either sign of delta."""
    np.testing.assert_allclose(np.asarray(risk.tightened_bound(jnp.float32([2.0, 3.0, -3.0]), 0.25)),
                               [1.5, 2.25, -3.75])
    rule = _lagrange_rule(lr_lambda=1.0, margin=0.25, lambda_max=100.0)
    # the variance at 0.9 delta: under the bound, over the tightened bound 0.75 delta
    lams, _ = _lagrange_steps(rule, [5.0, 5.0], [[0.9, 1.8]], [1.0, 2.0])
    np.testing.assert_allclose(lams[0], [5.0 + 0.15, 5.0 + 0.3], rtol=1e-5)
    # CVaR >= delta = -3 seen as -CVaR <= 3: a CVaR of -2.5 satisfies the bound, not delta + m |delta| = -2.25
    lams, _ = _lagrange_steps(rule, [5.0, 5.0], [[2.5, 2.0]], [3.0, 3.0])
    np.testing.assert_allclose(lams[0], [5.0 + 0.25, 5.0 - 0.25], rtol=1e-5)
    free, _ = _lagrange_steps(_lagrange_rule(lr_lambda=1.0, lambda_max=100.0), [5.0, 5.0], [[0.9, 1.8]], [1.0, 2.0])
    assert np.all(free[0] < 5.0), "without a margin the same measure lowers lambda"


def test_lagrange_delay_holds_lambda_while_its_ema_runs():
    """``multiplier_delay`` d: lambda stays at its start for updates 0..d-1 while the EMA follows
    the measures, then moves as a rule without the delay from that EMA."""
    measures = np.linspace(2.0, 4.0, 12)[:, None].repeat(2, 1)
    held, held_s = _lagrange_steps(_lagrange_rule(lr_lambda=0.1, variance_ema=0.5, multiplier_delay=8),
                                   [0.3, 0.0], measures, [1.0, 1.0])
    free, free_s = _lagrange_steps(_lagrange_rule(lr_lambda=0.1, variance_ema=0.5), [0.3, 0.0], measures, [1.0, 1.0])
    np.testing.assert_array_equal(held_s, free_s)
    assert np.all(held[:8] == np.float32([0.3, 0.0]))
    assert np.all(np.diff(held_s[:8, 0]) > 0), "the EMA runs during the delay"
    np.testing.assert_allclose(held[8], np.float32([0.3, 0.0]) + 0.1 * (held_s[8] - 1.0), rtol=1e-5)
    assert np.all(held[8:] > held[7])


def test_lagrange_fixed_rule_holds_lambda():
    """``fixed``: lambda stays where it started (per agent) whatever the measure, with or without a
    margin, a delay or a decay; the EMA still runs (it is reported)."""
    measures = np.random.default_rng(8).uniform(-10, 1e3, (30, 2))
    for options in (dict(), dict(margin=0.5, multiplier_delay=3, schedule="decay", lr_lambda=10.0)):
        rule = _lagrange_rule(multiplier="fixed", **options)
        lams, smoothed = _lagrange_steps(rule, [0.0, 2.5], measures, [1.0, 0.0])
        assert np.all(lams == np.float32([0.0, 2.5])), options
        np.testing.assert_allclose(smoothed[0], measures[0], rtol=1e-6)


def test_lagrange_decay_schedule_divides_the_step():
    """``schedule="decay"``: the step at update n is lr / (1 + n / decay_updates)."""
    rule = _lagrange_rule(multiplier="normalised", lr_lambda=0.2, schedule="decay", decay_updates=10, lambda_max=10.0)
    for n, factor in ((0, 1.0), (10, 0.5), (30, 0.25)):
        lams, _ = _lagrange_steps(rule, [1.0, 1.0], [[5.0, 0.0]], [1.0, 1.0], start=n)
        np.testing.assert_allclose(lams[0], [1.0 + 0.2 * factor, 1.0 - 0.2 * factor], rtol=1e-5, err_msg=f"n={n}")


def test_monte_carlo_vor_is_the_mean_per_state_unbiased_variance():
    x = np.random.default_rng(0).normal(size=(5, 7, 3)) * np.array([0.1, 1.0, 3.0])
    want = x.var(axis=1, ddof=1).mean(axis=0)
    np.testing.assert_allclose(np.asarray(risk.monte_carlo_vor(jnp.asarray(x, jnp.float32))), want, rtol=1e-5)


def test_per_action_variance_misses_the_variance_of_the_own_action():
    """Averaged over sampled actions, W - Q^2 is Lambda(x) - Var_a Q(x, a) (eq. 1 and the law of
    total variance): the variance of the agent's own action that ``actor_variance="action"`` leaves
    out (and so rewards), and that the ``choice`` and ``step`` terms measure."""
    rng = np.random.default_rng(1)
    q = rng.normal(size=(64, 10))
    w = q**2 + rng.uniform(0.1, 1.0, size=q.shape)
    per_action = np.mean(w - q**2, axis=0)
    state = np.asarray(risk.variance_of_return(jnp.asarray(w), jnp.asarray(q)))
    np.testing.assert_allclose(per_action, state - q.var(axis=0), rtol=1e-4, atol=1e-4)
    assert np.all(state - per_action > 0.1)


def test_choice_variance_is_the_variance_over_the_gumbel_max_choice():
    """risk.choice_variance(softmax(l), Q) is Var_j Q_j with j = argmax(l + Gumbel) (the
    Gumbel-max trick): 1,000,000 draws agree within 4 standard errors of the draws, for random
    logits and for a sharp policy (its top choice at p = 0.99, whose variance comes from its 1%
    other choices). The soft samples of a policy that is not sharp average their choices, so
    the ``step`` term over them sees less (here under 40% at p = 0.5)."""
    rng = np.random.default_rng(4)
    q = jnp.asarray(rng.normal(size=(5, 3)))  # choices on axis 0, 3 states
    for logits in (rng.normal(size=(3, 5)), np.log(np.array([[0.99] + [0.0025] * 4] * 3))):
        p = jnp.asarray(jax.nn.softmax(jnp.asarray(logits), axis=-1).T)
        exact = np.asarray(risk.choice_variance(p, q))
        j = np.concatenate([np.argmax(logits[None] + rng.gumbel(size=(200_000, 3, 5)), axis=-1)
                            for _ in range(5)])  # (draws, states)
        drawn = np.asarray(q)[j, np.arange(3)]
        se = drawn.var(axis=0) * np.sqrt((scipy.stats.kurtosis(drawn, axis=0, fisher=False) - 1) / len(drawn))
        assert np.all(np.abs(exact - drawn.var(axis=0)) < 4 * se), (exact, drawn.var(axis=0), se)
    logits = np.log(np.array([[0.5] + [0.125] * 4] * 3))
    exact = np.asarray(risk.choice_variance(jnp.asarray(jax.nn.softmax(jnp.asarray(logits), axis=-1).T), q))
    soft = jax.nn.softmax(jnp.asarray(logits)[None, None] + jnp.asarray(rng.gumbel(size=(2000, 4, 3, 5))), axis=-1)
    step = risk.action_variance(jnp.einsum("dksj,js->kds", soft, q))  # over the 4 samples: (draws, states)
    assert np.all(np.asarray(step.mean(0)) < 0.4 * exact)


def test_trainer_choice_variance_weighs_each_one_hot_own_action():
    """Trainer.choice_variance: agent i's critic at each one-hot own action (the others' actions
    kept), weighted by softmax(logits_i), against the critics applied to the rebuilt input."""
    tr = Trainer(Config(algo="rc-maddpg", constraint="actor", actor_variance="choice", delta=(1.0,), hidden=16,
                        buffer_size=100, warmup=100))
    run = tr.init(jnp.int32(0))
    rng = np.random.default_rng(5)
    obs = [jnp.asarray(rng.normal(size=(7, d)), jnp.float32) for d in tr.env.obs_dims]
    actions = jax.nn.softmax(jnp.asarray(rng.normal(size=(7, 2, 5)), jnp.float32), axis=-1)
    raw = [jnp.asarray(rng.normal(size=(7, 5)) * 2, jnp.float32) for _ in range(2)]
    got = np.asarray(tr.choice_variance(run.critics["q"], tr.critic_input(obs, actions), actions, raw))
    for i in range(2):
        q = np.stack([np.asarray(tr.critics_apply(run.critics["q"], tr.critic_input(obs, actions.at[:, i].set(jnp.eye(5)[j]))))[i]
                      for j in range(5)])
        p = np.asarray(jax.nn.softmax(raw[i], axis=-1)).T
        want = (p * q**2).sum(0) - (p * q).sum(0) ** 2
        np.testing.assert_allclose(got[i], want, rtol=1e-3, atol=1e-6)


def _per_step_variance_sum(m: MDP, Q, V):
    """sum_t gamma^(2t) E[Var_a Q(x_t, a)] from each state, by a linear solve."""
    v = np.mean((Q - V[:, None]) ** 2, axis=1)  # Var over the uniform policy's actions
    P_next = m.P[..., :N_S].mean(axis=1)  # (N_S, N_S) under the uniform policy
    return np.linalg.solve(np.eye(N_S) - GAMMA**2 * P_next, v)


def test_return_variance_is_the_sum_of_per_step_action_variances_when_deterministic():
    """risk.action_variance's premise: with deterministic transitions and rewards the variance
    of the return is E[sum_t gamma^(2t) Var_a Q(x_t, a)]; with random rewards it is not."""
    rng = np.random.default_rng(3)
    nxt = rng.integers(0, N_S + 1, size=(N_S, N_A))
    nxt[0, 0] = TERMINAL  # episodes can end
    P = np.zeros((N_S, N_A, N_S + 1))
    P[np.arange(N_S)[:, None], np.arange(N_A)[None, :], nxt] = 1.0
    mu = rng.uniform(-1.0, 2.0, P.shape)
    deterministic = MDP(P, mu, np.zeros_like(P))
    Q, W, V, U = exact_moments(deterministic)
    np.testing.assert_allclose(_per_step_variance_sum(deterministic, Q, V), U - V**2, rtol=1e-9, atol=1e-9)
    q = jnp.asarray(Q.T)  # actions on axis 0, as risk.action_variance takes them
    np.testing.assert_allclose(np.asarray(risk.action_variance(q)) * (N_A - 1) / N_A,
                               np.mean((Q - V[:, None]) ** 2, axis=1), rtol=1e-5)
    noisy = MDP(P, mu, np.full_like(P, 0.5))  # random rewards add variance the actions do not explain
    Q, W, V, U = exact_moments(noisy)
    assert np.all(U - V**2 > _per_step_variance_sum(noisy, Q, V) + 0.1)


# ====================================================================================
# 3. Through the trainer
# ====================================================================================

# XLA's CPU compiler at its default settings spends 20-40 s of CPU on one tiny run
# (init + train_chunk); at optimisation level 0 without the new fusion emitters it takes
# ~5 s. Neither changes what these tests look at.
_FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}

# the literal method: these runs test the previous defaults (the critics' estimate, the gradient
# multiplier from lambda = 0, ...) with the options each case names
TINY = dict(
    algo="rc-maddpg", method="literal", episodes=80, warmup=200, batch_size=64, buffer_size=2000, seeds=2,
    hidden=16, start_states=16, variance_samples=2,
)
# the adversary (agent 0) is constrained to zero variance, the good agent's bound is huge
DELTA = (0.0, 1e6)


def _train(cfg: Config):
    """A whole tiny run in one program: init every seed, then train_chunk over all rounds."""
    tr = Trainer(cfg)

    def program(seeds):
        return tr.train_chunk(jax.vmap(tr.init)(seeds), jnp.int32(0), tr.total_rounds)

    runs, frame, out = jax.jit(program, compiler_options=_FAST_COMPILE)(jnp.arange(cfg.seeds))
    out = {k: np.asarray(v) for k, v in out.items()}
    assert int(frame) == cfg.episodes * 25
    upd = out["updated"]
    assert upd.sum() == tr.total_rounds - cfg.warmup // cfg.train_every + 1
    return tr, runs, {k: v[upd] for k, v in out.items()}  # the rounds with an update


def _check_multiplier_basics(cfg, lam, v):
    """Shapes, the huge bound's lambda exactly 0, the zero bound's lambda > 0, projection."""
    assert lam.shape == v.shape == (len(lam), cfg.seeds, cfg.n_agents)
    assert np.all(np.isfinite(v)) and np.any(v != 0)
    assert np.all(lam[:, :, 1] == 0.0), "huge delta: the multiplier must never leave 0"
    assert np.all(lam >= 0) and np.all(lam <= lam.dtype.type(cfg.lambda_max))
    assert np.all(lam[:, :, 0].max(0) > 0), f"delta = 0: lambda never rose\n{lam[:, :, 0]}"
    assert np.any(lam[:, :, 0] == lam.dtype.type(cfg.lambda_max)), f"never clipped at lambda_max\n{lam[:, :, 0]}"


GRADIENT_RUNS = {
    "target": dict(constraint="target"),
    "actor": dict(constraint="actor"),
    # the choice term with the direct variance critic and the Monte Carlo estimate of Lambda_hat(s0)
    "actor-choice-rollout": dict(constraint="actor", actor_variance="choice", variance_estimate="rollout",
                                 rollout_states=4, rollout_samples=3, variance_critic="direct"),
    "actor-step-normalised": dict(constraint="actor", actor_variance="step", multiplier="normalised",
                                  variance_estimate="rollout", rollout_states=4, rollout_samples=3,
                                  variance_ema=0.3),
}


@pytest.fixture(scope="module")
def gradient_runs():
    """{name: (trainer, final runs, metrics of the updated rounds)}."""
    return {
        name: _train(Config(**TINY, **kw, delta=DELTA, lambda_max=1e-3, lr_lambda=1e-3))
        for name, kw in GRADIENT_RUNS.items()
    }


@pytest.mark.slow
@pytest.mark.xdist_group("gradient_runs")  # one worker: its cases share the fixture's four runs
@pytest.mark.parametrize("name", list(GRADIENT_RUNS))
def test_trainer_gradient_multiplier(gradient_runs, name):
    tr, runs, out = gradient_runs[name]
    mode = tr.cfg.constraint
    c = tr.cfg
    lam, v = out["lambda"], out["risk_s0"]  # (updates, seeds, A)
    _check_multiplier_basics(c, lam, v)
    # every step is Algorithm 1 line 12 on the estimate the trainer reported
    prev = np.broadcast_to(np.float32(c.lambda_inits()), (c.seeds, c.n_agents))
    delta = np.float32(c.deltas())
    smoothed = v[0]
    for k in range(len(lam)):
        smoothed = v[0] if k == 0 else np.float32(1 - c.variance_ema) * smoothed + np.float32(c.variance_ema) * v[k]
        err = smoothed - delta
        if c.multiplier == "normalised":
            err = np.where(delta > 0, np.clip(err / np.where(delta > 0, delta, 1), -1, 1), np.sign(err))
        want = np.clip(prev + np.float32(c.lr_lambda) * err, 0.0, c.lambda_max)
        np.testing.assert_allclose(lam[k], want, rtol=1e-5, atol=1e-9, err_msg=f"update {k}")
        prev = lam[k]
    np.testing.assert_array_equal(np.asarray(runs.risk.lam), lam[-1])
    # an actor term or a penalised critic leaves each agent's own noise scale at exactly 1
    assert all(np.all(np.asarray(a["noise"]) == 1.0) for a in (*runs.actors, *runs.actors_target))
    # the critics of each mode: Q and the variance critic, and the penalised Q in target mode
    losses = {"q_loss", "moment_loss"} | ({"penalised_loss"} if mode == "target" else set())
    assert losses == {k for k in out if k.endswith("_loss") and k != "actor_loss"}
    for name in losses:
        assert out[name].shape == (len(lam), c.seeds, c.n_agents) and np.all(np.isfinite(out[name]))


def test_trainer_fixed_multiplier_holds_each_agents_lambda_init():
    """``multiplier="fixed"`` holds each agent's lambda at its lambda_init (a frontier point, here
    one per agent) while the direct variance critic learns; under ``constraint="noise"`` each
    policy trains at its noise scale exp(-lambda_i), its target following by soft updates (no
    gradient reaches the scale, so Adam leaves it; tests/test_own_noise.py)."""
    cfg = Config(**TINY, constraint="noise", variance_critic="direct", multiplier="fixed", lambda_init=(0.0, 0.5),
                 delta=DELTA)
    tr, runs, out = _train(cfg)
    held = np.asarray([0.0, 0.5], np.float32)
    assert np.all(out["lambda"] == held) and np.all(np.asarray(runs.risk.lam) == held)
    scales = np.stack([np.asarray(a["noise"]) for a in runs.actors], -1)  # (seeds, A)
    np.testing.assert_allclose(scales, np.broadcast_to(np.exp(-held), scales.shape), rtol=1e-6)
    target = np.stack([np.asarray(a["noise"]) for a in runs.actors_target], -1)[:, 1]
    assert np.all((target < 1.0) & (target > np.exp(-0.5)))
    assert np.all(np.isfinite(out["moment_loss"])) and np.all(out["moment_loss"] > 0)
    assert np.all(np.isfinite(out["risk_s0"])) and np.any(out["risk_s0"] != 0)


# one step of the normalised multiplier from lambda = 5 at the full step (lr_lambda = 1), unsmoothed
MULTIPLIER_PROBE = dict(algo="rc-maddpg", method="literal", multiplier="normalised", variance_estimate="rollout",
                        rollout_states=8, rollout_samples=4, variance_ema=1.0, lr_lambda=1.0, lambda_init=(5.0,),
                        hidden=16, buffer_size=100, warmup=100)


def _first_estimate(key) -> np.ndarray:
    """The rollout estimate Lambda_hat(s0) (A,) that a fresh run's multiplier step sees with ``key``."""
    probe = Trainer(Config(**MULTIPLIER_PROBE, delta=(1.0,)))
    run = probe.init(jnp.int32(0))
    return np.asarray(jax.jit(probe.multiplier_step, compiler_options=_FAST_COMPILE)(run, key)[1]["risk_s0"],
                      np.float64)


def test_the_multiplier_aims_a_margin_under_the_bound():
    """``margin`` m moves the normalised multiplier's target to (1 - m) delta: an estimate at
    0.9 delta, which would lower lambda by the step x 0.1 without a margin, raises it with
    m = 0.25 by the step x (0.9 / 0.75 - 1)."""
    key = jax.random.PRNGKey(3)
    est = _first_estimate(key)
    assert np.all(est > 0)
    delta = tuple(est / 0.9)
    # without a margin lambda would fall by 0.1 (the relative violation -0.1); with it it rises
    np.testing.assert_allclose(np.asarray(risk.tightened_bound(jnp.asarray(delta), 0.0)), delta, rtol=1e-6)
    tr = Trainer(Config(**MULTIPLIER_PROBE, delta=delta, margin=0.25))
    new, metrics = jax.jit(tr.multiplier_step, compiler_options=_FAST_COMPILE)(tr.init(jnp.int32(0)), key)
    np.testing.assert_allclose(np.asarray(metrics["risk_s0"]), est, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(metrics["lambda"]), np.asarray(new.risk.lam))
    np.testing.assert_allclose(np.asarray(new.risk.lam), 5.0 + (0.9 / 0.75 - 1), rtol=1e-4)


def test_schedule_decay_decays_the_multipliers_step():
    """``schedule="decay"``: at update n the multiplier moves by lr_lambda / (1 + n / decay_updates)
    times the relative violation (``constant``: by lr_lambda), and the actors' and critics'
    optimisers carry a schedule (under ``constant`` none)."""
    key = jax.random.PRNGKey(3)
    delta = tuple(_first_estimate(key) / 0.9)  # the relative violation -0.1
    trainers = {s: Trainer(Config(**MULTIPLIER_PROBE, delta=delta, schedule=s, decay_updates=10))
                for s in ("constant", "decay")}
    for n, step in ((0, 1.0), (30, 0.25)):
        for schedule, want in (("constant", 1.0), ("decay", step)):
            tr = trainers[schedule]
            run = dataclasses.replace(tr.init(jnp.int32(0)), n_updates=jnp.int32(n))
            lam = jax.jit(tr.multiplier_step, compiler_options=_FAST_COMPILE)(run, key)[0].risk.lam
            np.testing.assert_allclose(np.asarray(lam), 5.0 - 0.1 * want, rtol=1e-4, err_msg=f"{schedule} at {n}")
    np.testing.assert_allclose(risk.decayed_step(1.0, 1.0, 30, 10), 0.25)
    structure = {s: (jax.tree_util.tree_structure(tr.actor_opt.init(run.actors)),
                     jax.tree_util.tree_structure(tr.critic_opt.init(run.critics)))
                 for s, tr in trainers.items() for run in [tr.init(jnp.int32(0))]}
    assert structure["constant"][0] != structure["decay"][0] and structure["constant"][1] != structure["decay"][1]


@pytest.mark.parametrize("multiplier", ["normalised", "gradient"])
def test_multiplier_delay_holds_lambda_while_the_estimate_runs(multiplier):
    """``multiplier_delay``: for the first updates lambda stays at lambda_init while the
    estimate's EMA follows the estimates; from then on it moves as without the delay."""
    key = jax.random.PRNGKey(3)
    delta = tuple(_first_estimate(key) / 0.9)  # the relative violation -0.1
    common = dict(MULTIPLIER_PROBE, delta=delta, multiplier=multiplier, variance_ema=0.5)
    free, held = (Trainer(Config(**common, multiplier_delay=d)) for d in (0, 10))
    step = jax.jit(lambda tr, run: tr.multiplier_step(run, key)[0], static_argnums=0, compiler_options=_FAST_COMPILE)
    for n in (1, 9, 10, 11):
        run = free.init(jnp.int32(0))
        run = dataclasses.replace(run, n_updates=jnp.int32(n),
                                  risk=dataclasses.replace(run.risk, smoothed=jnp.full_like(run.risk.smoothed, 7.0)))
        want, got = step(free, run).risk, step(held, run).risk
        np.testing.assert_allclose(np.asarray(got.smoothed), np.asarray(want.smoothed), rtol=1e-6)
        assert not np.allclose(np.asarray(got.smoothed), 7.0), "the estimate's EMA must run during the delay"
        assert not np.allclose(np.asarray(want.lam), 5.0), "the free multiplier must move for the test to see a hold"
        if n < 10:
            np.testing.assert_array_equal(np.asarray(got.lam), np.asarray(run.risk.lam), err_msg=f"update {n}")
        else:
            np.testing.assert_allclose(np.asarray(got.lam), np.asarray(want.lam), rtol=1e-6, err_msg=f"update {n}")


def test_rollout_estimate_is_the_evaluated_vor():
    """``variance_estimate="rollout"`` measures what ``riskmarl evaluate`` reports as ``vor``:
    two independent estimates of the same policies agree within their sampling error."""
    from riskmarl.experiments.evaluate import simulate_returns, EvalSettings

    cfg = Config(algo="rc-maddpg", delta=(1.0,), variance_estimate="rollout", rollout_states=96,
                 rollout_samples=16, hidden=16, buffer_size=100, warmup=100)
    tr = Trainer(cfg)
    runs = jax.vmap(tr.init)(jnp.arange(1))
    actors = jax.tree_util.tree_map(lambda x: x[0], runs.actors)

    def per_state(key):  # the trainer's estimate, kept per start state for its standard error
        S, K = cfg.rollout_states, cfg.rollout_samples
        k_states, k_roll = jax.random.split(key)
        states = jax.vmap(tr.env.reset_state)(jax.random.split(k_states, S))
        keys = jax.random.split(k_roll, S * K).reshape(S, K, -1)
        ret = jax.vmap(lambda st, ks: jax.vmap(lambda k: tr.rollout(actors, st, k, tr.T, "sample")[0])(ks))(states, keys)
        return risk.monte_carlo_vor(ret), jnp.var(ret, axis=1, ddof=1)

    key = jax.random.PRNGKey(7)
    est, per = jax.jit(per_state)(key)
    trainer_estimate = jax.jit(tr.rollout_start_state_variance, static_argnums=(2, 3))(
        actors, key, cfg.rollout_states, cfg.rollout_samples)
    np.testing.assert_allclose(np.asarray(trainer_estimate), np.asarray(est),
                               rtol=1e-5)
    settings = EvalSettings(episodes=2, start_states=200, rollouts=32, continuing_steps=25).validate(25)
    raw = simulate_returns(tr, runs, jax.random.PRNGKey(8), settings)
    ev = np.asarray(raw["vor_returns"], np.float64).var(axis=2, ddof=1)[0]  # (S0, A)
    se = np.sqrt(np.asarray(per).var(0) / cfg.rollout_states + ev.var(0) / ev.shape[0])
    diff = np.abs(np.asarray(est) - ev.mean(0))
    assert np.all(diff <= 4 * se), f"rollout estimate {np.asarray(est)} vs evaluate {ev.mean(0)} (se {se})"
    assert np.all(se < 0.25 * ev.mean(0)), "the comparison must be tighter than the quantity itself"


# ------------------------------------------------------------------ Config.validate

@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(algo="rc-maddpg", delta=(-0.1,)), "--delta must be >= 0"),
        (dict(algo="rc-maddpg", delta=(1.0, -2.0)), "--delta must be >= 0"),
        (dict(algo="rc-maddpg", delta=(float("nan"),)), "--delta must be finite"),
        (dict(algo="rc-maddpg", delta=(1.0, 2.0, 3.0)), "--delta needs 1 value or 2"),
        (dict(algo="rc-maddpg", adversaries=2, good=2, delta=(1.0, 2.0)), "--delta needs 1 value or 4"),
        (dict(algo="rc-maddpg", delta=()), "--delta needs 1 value or 2 .*got 0"),
        (dict(algo="maddpg", delta=(1.0,)), "--delta is only used with --algo rc-maddpg"),
        (dict(algo="rc-maddpg", delta=(1.0,), lambda_max=0.0), "--lambda-max must be > 0"),
        (dict(algo="rc-maddpg", delta=(1.0,), actor_variance="choice", action_head="gaussian", dynamics="mpe2"),
         "--actor-variance choice needs --action-head gumbel"),
        (dict(gaussian_std="learned"), "--gaussian-std learned needs --action-head gaussian"),
        (dict(algo="rc-maddpg", delta=(1.0,), lambda_max=-1.0), "--lambda-max must be > 0"),
        (dict(algo="rc-maddpg", delta=(1.0,), lambda_max=1.0, lambda_init=(2.0,)), "--lambda-init must be in"),
        (dict(algo="rc-maddpg", delta=(1.0,), lambda_init=(-0.1,)), "--lambda-init must be in"),
        (dict(algo="rc-maddpg", delta=(1.0,), lambda_init=(1.0, 2.0, 3.0)), "--lambda-init needs 1 value or 2"),
        (dict(algo="rc-maddpg", delta=(1.0,), margin=1.0), "--margin must be in"),
        (dict(algo="rc-maddpg", delta=(1.0,), multiplier_delay=-1), "--multiplier-delay must be >= 0"),
        (dict(algo="rc-maddpg", delta=(1.0,), margin=-0.1), "--margin must be in"),
        (dict(algo="rc-maddpg", delta=(1.0,), lr_lambda=0.0), "--lr-lambda must be > 0"),
        (dict(algo="rc-maddpg", method="choice", delta=(1.0,), actor_variance="step", variance_samples=1),
         "--actor-variance step needs --variance-samples >= 2"),
        (dict(algo="rc-maddpg", delta=(1.0,), actor_variance="step"), "--constraint noise has none"),
        (dict(algo="rc-maddpg", delta=(1.0,), constraint="actor"), "--constraint actor needs --actor-variance"),
        (dict(algo="rc-maddpg", delta=(1.0,), rollout_samples=1), "--rollout-samples must be >= 2"),
        (dict(algo="rc-maddpg", delta=(1.0,), variance_ema=0.0), r"--variance-ema must be in \(0, 1\]"),
        # a choice field takes exactly its listed values: a typo is an error, not another default
        (dict(algo="rc-maddpg", delta=(1.0,), method="Choice"),
         "unknown --method 'Choice'; allowed: noise, choice, step, literal, cvar"),
        (dict(algo="maddpg", multiplier="fixed", margin=0.1), "--multiplier, --margin: only used with --algo rc-maddpg"),
        (dict(algo="rc-maddpg", risk="cvar", delta=(-1.0,), method="choice"), "acts through its penalised critic"),
        (dict(schedule="Constant"), "unknown --schedule 'Constant'"),
        (dict(algo="rc-maddpg", delta=(1.0,), constraint="Actor"), "unknown --constraint 'Actor'"),
        (dict(task="simple_push"), "unknown --task"),
        (dict(task="predator-prey", obstacles=-1), "--obstacles must be an integer >= 0"),
        (dict(task="predator-prey", obstacles=1.5), "--obstacles must be of type int"),
        (dict(seeds=2.0), "--seeds must be of type int"),
        (dict(bootstrap_at_time_limit="yes"), "--bootstrap-at-time-limit must be of type bool"),
        (dict(gamma="0.9"), "--gamma must be of type float"),
        (dict(algo="rc-maddpg", delta=0.1), "--delta must be of type"),
        (dict(train_every=30), "--train-every must divide the episode length 25"),
    ],
)
def test_config_validate_rejects(kwargs, message):
    if "train_every" not in kwargs:  # the cadence needs the environment's episode length
        with pytest.raises(ConfigError, match=message):
            Config(**kwargs).validate()
    with pytest.raises(ConfigError, match=message):
        Trainer(Config(**kwargs))  # the trainer validates its configuration


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(algo="maddpg"),
        dict(algo="rc-maddpg", delta=(0.0,)),
        dict(algo="rc-maddpg", delta=(1.0, 2.0)),
        dict(algo="rc-maddpg", adversaries=2, good=1, delta=(1.0, 2.0, 3.0)),
        dict(algo="rc-maddpg", delta=(1.0,), lambda_init=(1.0,), lambda_max=1.0),
        dict(algo="rc-maddpg", delta=(1.0,), variance_ema=1.0, margin=0.0, multiplier_delay=0),
        dict(algo="rc-maddpg", risk="cvar", delta=(-1.0,)),
        dict(algo="rc-maddpg", delta=(1.0,), method="step", action_head="gaussian", dynamics="mpe2"),
    ],
)
def test_config_validate_accepts(kwargs):
    """validate returns the configuration resolved (MADDPG's itself), every option given kept,
    and validating it again changes nothing."""
    cfg = Config(**kwargs)
    valid = cfg.validate()
    assert valid == cfg.resolved() and valid.validate() == valid
    if cfg.constrained:
        assert valid.deltas().shape == valid.lambda_inits().shape == (cfg.n_agents,)
        # every option at a value, but the actor term where the constraint acts on the noise
        assert all(getattr(valid, f.name) is not None for f in METHOD_FIELDS
                   if not (f.name == "actor_variance" and valid.constraint == "noise"))
        assert all(getattr(valid, name) == value for name, value in kwargs.items())
    else:
        assert valid is cfg


# ------------------------------------------------------------------ methods and the risk part's pieces

def test_an_rc_maddpg_config_takes_its_methods_values():
    """An rc-maddpg configuration that names no method is the noise method, every risk option at
    its value; the choice method's lambda_init is 30 for the adversaries and 0 for the good
    agents, one per agent; an option given replaces the method's value alone; the other methods
    by name or by risk and head."""
    default = Config(algo="rc-maddpg", delta=(0.1,)).validate()
    assert default.method == "noise" and default.lambda_init == (0.0,)
    assert (default.constraint, default.actor_variance, default.variance_estimate, default.multiplier) == (
        "noise", None, "rollout", "normalised")
    assert all(getattr(default, f.name) == METHODS["noise"][f.name] for f in METHOD_FIELDS if f.name != "lambda_init")
    c = Config(algo="rc-maddpg", method="choice", delta=(0.1,)).validate()
    assert (c.constraint, c.actor_variance, c.variance_critic, c.variance_estimate, c.multiplier, c.schedule) == (
        "actor", "choice", "direct", "rollout", "normalised", "decay")
    assert (c.lr_lambda, c.lambda_max, c.variance_ema, c.margin, c.multiplier_delay) == (0.1, 300.0, 0.05, 0.25, 150)
    assert c.lambda_init == (30.0, 0.0)
    np.testing.assert_array_equal(c.lambda_inits(), [30.0, 0.0])
    for f in METHOD_FIELDS:
        if f.name != "lambda_init":
            assert getattr(c, f.name) == METHODS["choice"][f.name], f.name
    teams = Config(algo="rc-maddpg", method="choice", delta=(0.1,), adversaries=2, good=3).validate()
    assert teams.lambda_init == (30.0, 30.0, 0.0, 0.0, 0.0)
    # an option given replaces the method's, the others keep it
    given = Config(algo="rc-maddpg", method="choice", delta=(0.1,), multiplier="fixed", lambda_init=(1.0,),
                   margin=0.0).validate()
    assert (given.method, given.multiplier, given.lambda_init, given.margin) == ("choice", "fixed", (1.0,), 0.0)
    assert (given.variance_estimate, given.multiplier_delay, given.lr_lambda) == ("rollout", 150, 0.1)
    literal = Config(algo="rc-maddpg", delta=(0.1,), method="literal").validate()
    assert literal.lambda_init == (0.0,)
    assert all(getattr(literal, f.name) == METHODS["literal"][f.name] for f in METHOD_FIELDS if f.name != "lambda_init")
    assert (literal.constraint, literal.multiplier, literal.variance_estimate) == ("target", "gradient", "critic")
    assert Config(algo="rc-maddpg", risk="cvar", delta=(-1.0,)).validate().method == "cvar"
    step = Config(algo="rc-maddpg", delta=(0.1,), action_head="gaussian", dynamics="mpe2").validate()
    assert (step.method, step.actor_variance) == ("step", "step")
    # MADDPG has no risk part: nothing resolved
    assert Config().validate() == Config() and all(getattr(Config().validate(), f.name) is None for f in METHOD_FIELDS)
    # the trainer composes the plug-ins the resolved options name
    tr = Trainer(Config(algo="rc-maddpg", method="choice", delta=(0.1,), hidden=16, buffer_size=100, warmup=100))
    assert tr.cfg == Config(algo="rc-maddpg", method="choice", delta=(0.1,), hidden=16, buffer_size=100,
                            warmup=100).resolved()
    assert tr.risk.term is actor_terms.choice and tr.risk.multiplier.rule is multipliers.normalised
    assert tr.risk.multiplier.delay == 150 and tr.risk.multiplier.decays
    assert tr.critic_names == ("q", "moment") and tr.risk.actor_critic == "q"
    np.testing.assert_array_equal(np.asarray(tr.init(jnp.int32(0)).risk.lam), np.float32([30.0, 0.0]))


def test_maddpg_has_no_risk_part():
    """MADDPG's run: no risk state, nothing tracked along the episode (nor in the replay), only the
    Q critics; its multiplier step is the identity with no metrics, and its update reports none."""
    tr = Trainer(Config(hidden=16, buffer_size=100, warmup=100))
    run = tr.init(jnp.int32(0))
    assert run.risk is None and run.tracked is None and run.replay.tracked is None
    assert set(run.critics) == set(run.critics_target) == {"q"} and tr.critic_names == ("q",)
    assert len(run.critics["q"]) == tr.cfg.n_agents
    same, metrics = tr.multiplier_step(run, jax.random.PRNGKey(0))
    assert same is run and metrics == {}
    out = jax.eval_shape(tr.update, run)[1]
    assert set(out) == {"q_loss", "actor_loss", "q_mean"}
    assert tr.sample_batch(run, jax.random.PRNGKey(1)).tracked is None


@pytest.mark.parametrize("method, critics, measure", [
    ("choice", ("q", "moment"), None),
    ("literal", ("q", "moment", "penalised"), None),
    ("cvar", ("q", "penalised"), (2,)),
])
def test_rc_maddpg_run_state_per_method(method, critics, measure):
    """RC-MADDPG's run: a RiskState of per-agent lambdas and EMA, the measure's state (CVaR's nu,
    else None) and what it tracks (CVaR's return so far, also per transition in the replay), and
    its update reports lambda and the estimate."""
    cfg = Config(algo="rc-maddpg", method=method, risk="cvar" if method == "cvar" else "variance",
                 delta=(-1.0,) if method == "cvar" else (1.0,), hidden=16, buffer_size=100, warmup=100)
    tr = Trainer(cfg)
    run = tr.init(jnp.int32(0))
    assert isinstance(run.risk, RiskState) and tr.critic_names == critics and tuple(run.critics) == critics
    assert run.risk.lam.shape == run.risk.smoothed.shape == (2,)
    if measure is None:
        assert run.risk.measure is None and run.tracked is None and run.replay.tracked is None
    else:
        assert run.risk.measure.shape == run.tracked.shape == measure and run.replay.tracked.shape == (100, 2)
        assert tr.critic_sizes["penalised"][0] == tr.critic_in + 2  # the augmented state [x, s_i, t / T]
    out = jax.eval_shape(tr.update, run)[1]
    assert {"lambda", "risk_s0"} <= set(out) and out["lambda"].shape == out["risk_s0"].shape == (2,)
    assert {k for k in out if k.endswith("_loss") and k != "actor_loss"} == {f"{name}_loss" for name in critics}
