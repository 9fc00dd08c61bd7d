"""The Lagrange multiplier: one rule per update and the wrapper every rule shares.

A rule (``RULES[Config.multiplier]``) maps (lambda, smoothed estimate, bound, step, lambda_max)
to the next lambda. ``Lagrange`` composes it with what every rule needs: the margin under the
bound, the step's schedule, the estimate's EMA and the delay before lambda moves (in the
spirit of OmniSafe's ``Lagrange``). It sees a measure bounded from above: the variance, or
the negated CVaR (``measures``).
"""

from __future__ import annotations

import jax.numpy as jnp

from riskmarl.algos import risk


def gradient(lam, smoothed, bound, step, lam_max):
    """Projected gradient ascent on the violation (eq. 4; Algorithm 1 line 12): the paper's."""
    return risk.lagrange_update(lam, smoothed, bound, step, lam_max)


def normalised(lam, smoothed, bound, step, lam_max):
    """Eq. 4's step on the relative violation (``risk.relative_violation``): lambda moves at most
    ``step`` per update, whatever the measure's scale."""
    rel = risk.relative_violation(smoothed, bound)
    return risk.lagrange_update(lam, rel, jnp.zeros_like(rel), step, lam_max)


def fixed(lam, smoothed, bound, step, lam_max):
    """lambda held where it started: a point of the reward-risk frontier (0: the control)."""
    return lam


RULES = {"gradient": gradient, "normalised": normalised, "fixed": fixed}


class Lagrange:
    """One multiplier per agent on the slowest timescale: ``rule`` applied to the EMA of the
    estimate against the bound tightened by the margin, with a decaying or constant step,
    lambda held at its start for the first ``multiplier_delay`` updates."""

    def __init__(self, cfg):
        self.rule = RULES[cfg.multiplier]
        self.margin, self.ema, self.delay, self.lam_max = cfg.margin, cfg.variance_ema, cfg.multiplier_delay, cfg.lambda_max
        self.lr, self.decays, self.decay_updates = cfg.lr_lambda, cfg.schedule == "decay", cfg.decay_updates

    def step(self, lam, smoothed, measure, bound, n_updates):
        """The next (lambda, smoothed estimate) from this update's ``measure`` (A,)."""
        smoothed = risk.seeded_ema(smoothed, measure, self.ema, n_updates == 0)
        step = risk.decayed_step(self.lr, 1.0, n_updates, self.decay_updates) if self.decays else self.lr
        new = self.rule(lam, smoothed, risk.tightened_bound(bound, self.margin), step, self.lam_max)
        return jnp.where(n_updates < self.delay, lam, new), smoothed
