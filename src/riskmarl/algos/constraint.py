"""RC-MADDPG's risk part, composed of its plug-ins; MADDPG's is ``Unconstrained``.

``Constrained`` holds a risk measure (``measures``), the multiplier (``multipliers.Lagrange``)
and, where the constraint acts in the actor loss, an actor term (``actor_terms``); where it
acts on the agents' own noise (``constraint="noise"``), the multiplier sets each actor's noise
scale (``risk.own_noise_scale``). The trainer calls the same methods on either object and
branches on none of them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from riskmarl.algos import actor_terms, risk
from riskmarl.algos.measures import MEASURES
from riskmarl.algos.multipliers import Lagrange


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RiskState:
    """One seed's risk part (a pytree; vmapped over seeds)."""

    lam: jax.Array
    """(A,) the Lagrange multipliers."""
    smoothed: jax.Array
    """(A,) the EMA of the measure the multiplier sees (Lambda_hat(s0), or -CVaR_hat)."""
    measure: jax.Array | None
    """The measure's own state (CVaR: its learned VaR nu, (A,); the variance: None)."""


class Unconstrained:
    """MADDPG: no risk critics, no risk state, the actor on Q alone."""

    critics = ()
    actor_critic = "q"
    own_samples = 1

    def critic_sizes(self, critic_in: int) -> dict[str, int]:
        return {}

    def init(self, cfg, dtype) -> None:
        return None

    def tracked(self, n_agents: int, dtype) -> None:
        return None

    def track(self, tracked, rewards, t, done):
        return None, None

    def inputs(self, tr, state, x, tracked, t) -> dict:
        return {"actor": x}

    def targets(self, tr, run, batch, x_next, q_next, key) -> dict:
        return {}

    def actor_loss(self, tr, run, actors, critics, x, others, raw, noise, q, key):
        return -q

    def step(self, tr, run, key):
        return run, {}


class Constrained(Unconstrained):
    """RC-MADDPG: the measure's critics and state, its penalty in the actor's critic's target
    (``constraint="target"``), an actor term (``"actor"``) or the agents' own noise scales
    (``"noise"``), and the multiplier's step."""

    def __init__(self, cfg):
        self.measure = MEASURES[cfg.risk](cfg)
        self.multiplier = Lagrange(cfg)
        self.critics, self.actor_critic = self.measure.critics, self.measure.actor_critic
        self.term = actor_terms.TERMS[cfg.actor_variance] if cfg.constraint == "actor" else None
        self.own_samples = actor_terms.samples(cfg.actor_variance, cfg.variance_samples) if self.term else 1
        self.steers_noise = cfg.constraint == "noise"

    def critic_sizes(self, critic_in: int) -> dict[str, int]:
        return self.measure.critic_sizes(critic_in)

    def init(self, cfg, dtype) -> RiskState:
        return RiskState(lam=jnp.asarray(cfg.lambda_inits(), dtype), smoothed=jnp.zeros((cfg.n_agents,), dtype),
                         measure=self.measure.init(cfg.n_agents, dtype))

    def tracked(self, n_agents: int, dtype):
        return self.measure.tracked(n_agents, dtype)

    def track(self, tracked, rewards, t, done):
        return self.measure.track(tracked, rewards, t, done)

    def inputs(self, tr, state, x, tracked, t) -> dict:
        return self.measure.inputs(tr, state, x, tracked, t)

    def targets(self, tr, run, batch, x_next, q_next, key) -> dict:
        return self.measure.targets(tr, run, batch, x_next, q_next, key)

    def actor_loss(self, tr, run, actors, critics, x, others, raw, noise, q, key):
        """-Q, plus lambda times the actor term in ``actor`` mode (the penalty is in Q's target else)."""
        if self.term is None:
            return -q
        term = self.term(tr, run, actors, critics, x, others, raw, noise, key)
        return risk.mean_variance_actor_loss(q, term, run.risk.lam[:, None])

    def step(self, tr, run, key):
        """The measure's estimate, then the multiplier's step on it (and under ``"noise"`` each
        actor's noise scale from it); the metrics of both."""
        measure_state, estimate, measure, bound = self.measure.estimate(tr, run, key)
        lam, smoothed = self.multiplier.step(run.risk.lam, run.risk.smoothed, measure, bound, run.n_updates)
        actors = run.actors
        if self.steers_noise:
            actors = tuple({**a, "noise": s} for a, s in zip(actors, risk.own_noise_scale(lam)))
        run = dataclasses.replace(run, actors=actors, risk=RiskState(lam=lam, smoothed=smoothed, measure=measure_state))
        return run, {"lambda": lam, "risk_s0": estimate}
