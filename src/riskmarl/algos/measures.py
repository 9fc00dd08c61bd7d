"""The risk measures RC-MADDPG bounds: each one plug-in (``MEASURES[Config.risk]``).

A measure owns its critics (names and input sizes), its part of the run state, what it
tracks along an episode while collecting (stored beside each transition), its critics' TD
targets and inputs, its estimate at the start states, and the sense of its bound: the
multiplier (``multipliers.Lagrange``) sees a measure bounded from above, the variance or the
negated CVaR. The equations are in ``risk``; docs/algorithm.md, "RC-MADDPG" and "CVaR".
"""

from __future__ import annotations

import jax.numpy as jnp

from riskmarl.algos import risk


class Variance:
    """The variance of return, vor_i <= delta_i (the paper): a variance critic (W = E[R^2 | x, a]
    or Var[R | x, a] itself) and, where the constraint acts through the target, the penalised
    critic of r - lambda (Lambda(x) - delta) (Algorithm 1 line 9)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.critics = ("moment",) + (("penalised",) if cfg.constraint == "target" else ())
        self.actor_critic = "penalised" if cfg.constraint == "target" else "q"
        self.direct = cfg.variance_critic == "direct"

    def critic_sizes(self, critic_in: int) -> dict[str, int]:
        return {name: critic_in for name in self.critics}

    def init(self, n_agents: int, dtype):
        return None

    def tracked(self, n_agents: int, dtype):
        return None

    def track(self, tracked, rewards, t, done):
        return None, None

    def inputs(self, tr, state, x, tracked, t) -> dict:
        """Every critic's input, and the actor's critic's under ``"actor"``: the critics' x."""
        return {name: x for name in (*self.critics, "actor")}

    def targets(self, tr, run, batch, x_next, q_next, key) -> dict:
        c = self.cfg
        m_next = tr.critics_apply(run.critics_target["moment"], x_next)
        if self.direct:
            q_now = tr.critics_apply(run.critics["q"], batch.x)
            targets = {"moment": risk.direct_variance_target(batch.r, q_now, q_next, m_next, c.gamma, batch.mask)}
        else:
            targets = {"moment": risk.second_moment_target(batch.r, q_next, m_next, c.gamma, batch.mask)}
        if "penalised" in self.critics:
            variance = tr.state_variance(run.critics, run.actors, batch.obs, batch.t, key)
            r_pen = risk.penalised_reward(batch.r, run.risk.lam[:, None], variance, tr.delta[:, None])
            q_pen_next = tr.critics_apply(run.critics_target["penalised"], x_next)
            targets["penalised"] = risk.q_target(r_pen, q_pen_next, c.gamma, batch.mask)
        return targets

    def moments_variance(self, m, q):
        """Lambda(x) from the variance critic's and Q's values at K sampled joint actions on axis 0."""
        return risk.direct_state_variance(m, q) if self.direct else risk.variance_of_return(m, q)

    def of_returns(self, run, returns):
        """The measure of rollout returns (S0, K, A) the multiplier bounds from above, (A,):
        Lambda_hat(s0) (``risk.monte_carlo_vor``)."""
        return risk.monte_carlo_vor(returns)

    def score_weights(self, run, returns):
        """The likelihood ratio's weight of every rollout (S0, K, A) (``risk.variance_score_weights``)."""
        return risk.variance_score_weights(returns)

    def estimate(self, tr, run, key):
        """(measure state, Lambda_hat(s0), the measure and bound the multiplier sees): Monte Carlo
        over rollouts of the current policies, or the critics' at fresh start states."""
        c = self.cfg
        if c.variance_estimate == "rollout":
            estimate = tr.rollout_start_state_variance(run.actors, key, c.rollout_states, c.rollout_samples)
        else:
            estimate = tr.start_state_variance(run.critics, run.actors, key, c.start_states)
        return run.risk.measure, estimate, estimate, tr.delta


class CVaR:
    """CVaR_alpha of the discounted return, CVaR_i >= delta_i (the supplement; Chow et al. 2018):
    a learned VaR nu per agent and a penalised critic on the augmented state [x, s_i, t / T],
    s_i the shortfall from nu of the return so far, which collecting tracks."""

    def __init__(self, cfg):
        self.cfg = cfg
        # in the actor loss (a rollout term) CVaR needs no critic of its own and tracks nothing
        self.penalised = cfg.constraint == "target"
        self.critics = ("penalised",) if self.penalised else ()
        self.actor_critic = "penalised" if self.penalised else "q"

    def critic_sizes(self, critic_in: int) -> dict[str, int]:
        return {"penalised": critic_in + 2} if self.penalised else {}

    def init(self, n_agents: int, dtype):
        return jnp.zeros((n_agents,), dtype)  # nu

    def tracked(self, n_agents: int, dtype):
        return jnp.zeros((n_agents,), dtype) if self.penalised else None  # the episode's discounted return so far

    def track(self, so_far, rewards, t, done):
        """(the return so far after this step, the one before it: what the transition stores)."""
        if not self.penalised:
            return None, None
        return jnp.where(done, 0.0, risk.return_so_far(so_far, rewards, t, self.cfg.gamma)), so_far

    def augmented(self, tr, nu, x, so_far, t) -> list:
        """Every agent's penalised-critic input [x, s_i, t / T], s_i = ``risk.shortfall_state``, a
        list of one (*batch, critic_in + 2) per agent."""
        s = risk.shortfall_state(nu[:, None], so_far, t, self.cfg.gamma)  # (A, *batch)
        time = jnp.broadcast_to(t / tr.T, x.shape[:-1]).astype(tr.dtype)[..., None]
        return [jnp.concatenate([x, s_i[..., None], time], axis=-1) for s_i in s]

    def inputs(self, tr, state, x, so_far, t) -> dict:
        if not self.penalised:
            return {"actor": x}
        pen = self.augmented(tr, state.measure, x, so_far, t)
        return {"penalised": pen, "actor": pen}

    def targets(self, tr, run, batch, x_next, q_next, key) -> dict:
        if not self.penalised:
            return {}
        c, nu = self.cfg, run.risk.measure
        so_far_next = risk.return_so_far(batch.tracked, batch.r, batch.t, c.gamma)
        q_pen_next = tr.critics_apply(run.critics_target["penalised"],
                                      self.augmented(tr, nu, x_next, so_far_next, batch.t_next))
        s_next = risk.shortfall_state(nu[:, None], so_far_next, batch.t_next, c.gamma)
        return {"penalised": risk.cvar_penalised_target(batch.r, q_pen_next, s_next, run.risk.lam[:, None],
                                                        c.cvar_alpha, c.gamma, batch.t_next >= tr.T)}

    def of_returns(self, run, returns):
        """-CVaR_hat at the learned nu of rollout returns (S0, K, A), all pooled, (A,): the measure
        the multiplier bounds from above."""
        return -risk.cvar_rockafellar_uryasev(run.risk.measure, returns.reshape(-1, returns.shape[-1]),
                                              self.cfg.cvar_alpha)

    def score_weights(self, run, returns):
        """The likelihood ratio's weight of every rollout (S0, K, A) (``risk.shortfall_score_weights``)."""
        return risk.shortfall_score_weights(run.risk.measure, returns, self.cfg.cvar_alpha)

    def estimate(self, tr, run, key):
        """nu's step, then CVaR_hat at it over one pool of rollout returns (start states and
        noise alike); the multiplier sees -CVaR_hat under -delta."""
        c = self.cfg
        returns = tr.rollout_returns(run.actors, key, c.rollout_states, c.rollout_samples)[0].reshape(-1, c.n_agents)
        # nu starts at the first pool's alpha-quantile: the estimate at a nu far from it is far
        # too low, and would wind the multiplier up before anything is learned
        nu = jnp.where(run.n_updates == 0, jnp.quantile(returns, c.cvar_alpha, axis=0), run.risk.measure)
        nu = risk.var_step(nu, returns, c.cvar_alpha, c.lr_nu)
        estimate = risk.cvar_rockafellar_uryasev(nu, returns, c.cvar_alpha)
        return nu, estimate, -estimate, -tr.delta


MEASURES = {"variance": Variance, "cvar": CVaR}
