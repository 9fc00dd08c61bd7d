"""The risk part of RC-MADDPG: moment critics, variance of return, CVaR, Lagrange multiplier.

Each function is one equation; its docstring names where it comes from. Conventions:
rewards (MPE), not costs, so the penalty is subtracted where the paper adds it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def q_target(r, q_next, gamma, mask):
    """TD target of the first moment: y = r + gamma * Q'(x', a') (Algorithm 1 line 9, lambda = 0)."""
    return r + gamma * mask * q_next


def second_moment_target(r, q_next, w_next, gamma, mask):
    """TD target of the second moment W ~ E[R^2 | x, a] (Sobel 1982; Tamar et al. 2016).

    y^W = r^2 + 2 gamma r Q'(x', a') + gamma^2 W'(x', a'); ``mask`` is 0 where the
    return ends (no bootstrap), 1 otherwise.
    """
    return r**2 + mask * (2.0 * gamma * r * q_next + gamma**2 * w_next)


def variance_of_return(w, q):
    """Lambda = U - V^2 (paper eq. 1), with W standing for U = E[R^2] and Q for V.

    Inputs carry the sampled joint actions on axis 0: with stochastic policies the
    state's variance is mean_k W(x, a_k) - (mean_k Q(x, a_k))^2. Not clamped: it can be
    negative while the critics learn.
    """
    return jnp.mean(w, axis=0) - jnp.mean(q, axis=0) ** 2


VARIANCE_DDOF = 1  # unbiased sample variances wherever a variance of returns is measured


def monte_carlo_vor(returns):
    """E_s0[Var(R | s0)] from sampled returns (..., S0, K, A): the per-start-state variance over
    the K rollouts (unbiased) averaged over the start states, (..., A). docs/algorithm.md, "Metrics"
    ``vor``; a NumPy array (evaluation, float64) or a JAX array (training) alike."""
    return returns.var(axis=-2, ddof=VARIANCE_DDOF).mean(axis=-2)


def direct_variance_target(r, q, q_next, var_next, gamma, mask):
    """TD target of a critic of Var[R | x, a] itself (Sherstan et al. 2018), beyond the paper.

    y^Var = delta^2 + gamma^2 Var'(x', a') with the TD error delta = r + gamma Q'(x', a') - Q(x, a).
    It learns the variance directly instead of as W - Q^2, a small difference of two
    large, separately learned numbers when |Q| is large and the variance is small.
    """
    td = r + gamma * mask * q_next - q
    return td**2 + mask * gamma**2 * var_next


def direct_state_variance(var, q):
    """Lambda(x) from a direct variance critic (law of total variance over K sampled joint
    actions on axis 0): mean_k Var(x, a_k) + variance over k of Q(x, a_k)."""
    return jnp.mean(var, axis=0) + jnp.var(q, axis=0)


def action_variance(q):
    """Var_k Q(x, a_k) over K sampled actions on axis 0 (unbiased): the variance one step of
    action noise adds to the return.

    Where transitions and rewards are deterministic given the joint action (Keep-Away),
    R - V(s0) = sum_t gamma^t (Q(x_t, a_t) - V(x_t)) is a sum of martingale differences, so
    Var(R | s0) = E[sum_t gamma^(2t) Var_a Q(x_t, a)] exactly: the return's variance is these
    per-step terms along the trajectory, with no variance critic (beyond the paper).
    """
    return jnp.var(q, axis=0, ddof=VARIANCE_DDOF)


def choice_variance(probs, q):
    """Var_{j ~ Cat(probs)} Q(x, e_j) = sum_j p_j Q_j^2 - (sum_j p_j Q_j)^2, exactly, over the
    agent's discrete choices j on axis 0 (``probs`` and ``q`` alike): the variance its own
    choice adds in one step, the Gumbel-max trick's argmax(logits + g) ~ Cat(softmax(logits)).
    Soft samples of a policy that spreads its probability average its choices, so their
    variance (``action_variance``) is lower and rewards that hedge; this one does not (beyond
    the paper)."""
    mean = jnp.sum(probs * q, axis=0)
    return jnp.maximum(jnp.sum(probs * q**2, axis=0) - mean**2, 0.0)


def variance_score_weights(returns):
    """The likelihood ratio's weights for the gradient of E_s0[Var(R | s0)] (Tamar et al. 2012),
    from K >= 3 rollouts per start state on axis -2: w_k = (R_k - m_-k)^2 - K/(K-1) v_-k, with
    m_-k and v_-k the mean and unbiased variance of the other rollouts. As E[score] = 0,
    grad Var(R) = E[(R^2 - 2 mu R) score] = E[((R - m)^2 - c) score] for any m and c independent
    of the rollout, so with the other rollouts' mean_k w_k score_k is unbiased."""
    k = returns.shape[-2]
    r = returns - jnp.mean(returns, axis=-2, keepdims=True)  # centred: the sums below lose nothing in float32
    total, squares = jnp.sum(r, axis=-2, keepdims=True), jnp.sum(r**2, axis=-2, keepdims=True)
    mean_others = (total - r) / (k - 1)
    var_others = (squares - r**2 - (k - 1) * mean_others**2) / (k - 2)
    return (r - mean_others) ** 2 - k / (k - 1) * var_others


def shortfall_score_weights(nu, returns, alpha):
    """The likelihood ratio's weights for the gradient of -CVaR_alpha in the Rockafellar-Uryasev
    form at a fixed nu (``cvar_rockafellar_uryasev``): (nu - R_k)^+ / alpha less the mean of the
    other rollouts' from the same start state (axis -2), a baseline independent of rollout k."""
    k = returns.shape[-2]
    f = jnp.maximum(nu - returns, 0.0) / alpha
    return f - (jnp.sum(f, axis=-2, keepdims=True) - f) / (k - 1)


def cvar_rockafellar_uryasev(nu, returns, alpha):
    """CVaR_alpha(R) in the Rockafellar-Uryasev form at nu, reward convention (docs/algorithm.md,
    "CVaR"): nu - E[(nu - R)^+] / alpha over the samples on axis 0. Its maximum over nu, at the
    alpha-quantile VaR_alpha, is the mean of the worst alpha-fraction of R; at any other nu it
    is lower, so with a learned nu it errs on the safe side."""
    return nu - jnp.mean(jnp.maximum(nu - returns, 0.0), axis=0) / alpha


def var_step(nu, returns, alpha, step):
    """One stochastic gradient ascent step of nu on ``cvar_rockafellar_uryasev`` (Chow et al.
    2018; the supplement's step 0.01): d/dnu = 1 - P(R < nu) / alpha, zero at the alpha-quantile,
    from the samples on axis 0. Chow et al. scale it by the multiplier; unscaled, nu tracks
    VaR_alpha while the constraint is slack too, so the multiplier sees a CVaR estimate from
    the start."""
    return nu + step * (1.0 - jnp.mean(returns < nu, axis=0) / alpha)


def return_so_far(so_far, r, t, gamma):
    """sum_{k<=t} gamma^k r_k from sum_{k<t} gamma^k r_k and the reward r_t of step t: the
    discounted return of the episode so far, which the augmented state needs."""
    return so_far + gamma**t * r


def shortfall_state(nu, so_far, t, gamma):
    """Chow et al. 2018's augmented state s_t = (nu - sum_{k<t} gamma^k r_k) / gamma^t: what the
    return to go must still reach for the whole return to reach nu, in its own units."""
    return (nu - so_far) / gamma**t


def cvar_penalised_target(r, q_next, s_next, lam, alpha, gamma, end):
    """TD target of the CVaR-penalised critic on the augmented state (Chow et al. 2018, in
    reward convention): y = r + gamma (-(lam / alpha) (s')^+ where the episode ends at x',
    else Q_pen(x', s', a')). From s_0 = nu its value is E[R - (lam / alpha) (nu - R)^+], the
    policy's part of the Lagrangian E[R] + lam (nu - E[(nu - R)^+] / alpha - delta)."""
    return r + gamma * jnp.where(end, -(lam / alpha) * jnp.maximum(s_next, 0.0), q_next)


def penalised_reward(r, lam, variance, delta):
    """Reward of the actor's critic in ``target`` mode (Algorithm 1 line 9, eq. 4).

    The paper's cost c + lambda (Lambda(s) - delta) in reward convention.
    """
    return r - lam * (variance - delta)


def mean_variance_actor_loss(q, variance, lam):
    """``actor`` mode's loss -Q + lambda Lambda, the Lagrangian of eq. 4 at the replay state, with
    the actor term's Lambda (``actor_terms``). A heuristic gradient: it differentiates a
    variance at replay states instead of Lambda(s0)."""
    return -q + lam * variance


def own_noise_scale(lam):
    """The noise scale sigma_i = exp(-lambda_i) on agent i's own action noise under
    ``constraint="noise"`` (beyond the paper): the multiplier actuates the agent's own
    randomness, which carries most of its return's variance, instead of pricing a risk term.
    The gumbel head then samples softmax(logits + sigma g), the gaussian clip(mean + sigma std n):
    at lambda = 0 the policy of MADDPG, as lambda grows its deterministic action."""
    return jnp.exp(-lam)


def lagrange_update(lam, variance_s0, delta, step, lam_max):
    """Projected gradient ascent on the multiplier (eq. 4; Algorithm 1 line 12).

    lambda <- clip(lambda + b (Lambda_hat(s0) - delta), 0, lambda_max).
    """
    return jnp.clip(lam + step * (variance_s0 - delta), 0.0, lam_max)


def decayed_step(base, power, n, decay_updates):
    """A decaying step size a_n = a_0 / (1 + n / decay_updates)^power after n updates: with
    p = 0.6 (critic), 0.8 (actor), 1.0 (multiplier) it meets the two-timescale conditions
    sum a_n = inf, sum a_n^2 < inf, lambda's step = o(actor's) = o(critic's) (the supplement)."""
    return base / (1.0 + n / decay_updates) ** power


def tightened_bound(bound, margin):
    """The multiplier's target under a bound on a measure bounded from above: bound - m |bound|
    (Config.margin, beyond the paper; m = 0 is the bound itself)."""
    return bound - margin * jnp.abs(bound)


def seeded_ema(average, value, rate, first):
    """Exponential moving average (1 - rate) average + rate value, seeded by the first value
    (``first``), so that no zero start biases it: the multiplier's smoothed estimate."""
    return jnp.where(first, value, (1.0 - rate) * average + rate * value)


def relative_violation(variance_s0, delta):
    """(Lambda_hat(s0) - delta) / delta clipped to [-1, 1] (+-1 by sign where delta = 0): the
    error of ``multiplier="normalised"``, beyond the paper.

    The paper's step b (Lambda_hat - delta) has the units of the variance, so one b cannot
    serve agents whose variances differ tenfold, and a random policy's variance (tens of
    times a trained one's) winds the multiplier up before anything is learned. Relative
    and bounded, the error moves lambda by at most b per update, for every agent alike.
    """
    scale = jnp.abs(delta)  # a CVaR's bound, negated, may be of either sign
    safe = jnp.where(scale > 0, scale, 1.0)
    return jnp.where(scale > 0, jnp.clip((variance_s0 - delta) / safe, -1.0, 1.0), jnp.sign(variance_s0 - delta))
