"""RC-MADDPG's named methods: each a complete setting of the risk options of ``Config``.

A method is data, not code: the trainer composes the risk measure, the multiplier rule and
the actor term these settings name. ``--method NAME`` picks one; an option given on its own
replaces the method's value. docs/algorithm.md, "Methods", says what each does and
docs/results.md what each has measured.
"""

from __future__ import annotations

LITERAL = dict(
    constraint="target", actor_variance="action", variance_critic="second-moment", variance_estimate="critic",
    multiplier="gradient", lr_lambda=1e-3, lambda_init=(0.0, 0.0), lambda_max=100.0, variance_ema=1.0, margin=0.0,
    multiplier_delay=0, schedule="constant",
)
"""The paper's Algorithm 1 as written: the penalty in the actor's critic's target, the critics'
variance W - Q^2, the critics' estimate at the start states, gradient ascent on lambda."""

METHODS: dict[str, dict] = {
    # the project's method (the demo; issue 42's study): the multiplier steers each agent's own
    # action noise, sigma_i = exp(-lambda_i), no actor term; the Monte Carlo estimate, the
    # normalised multiplier that waits 150 updates, aims 25% under the bound and decays with
    # every step
    "noise": dict(
        LITERAL, constraint="noise", actor_variance=None, variance_critic="direct", variance_estimate="rollout",
        multiplier="normalised", lr_lambda=0.01, lambda_init=(0.0, 0.0), lambda_max=10.0, variance_ema=0.05,
        margin=0.25, multiplier_delay=150, schedule="decay",
    ),
    # the previous method (Table 1 at 30 seeds in results/paper): the variance of each agent's own
    # discrete choice in its actor loss, the Monte Carlo estimate, the normalised multiplier
    # that waits 150 updates, aims 25% under the bound and decays with every step; the
    # adversaries' multipliers start where their own frontier meets their bound
    "choice": dict(
        LITERAL, constraint="actor", actor_variance="choice", variance_critic="direct", variance_estimate="rollout",
        multiplier="normalised", lr_lambda=0.1, lambda_init=(30.0, 0.0), lambda_max=300.0, variance_ema=0.05,
        margin=0.25, multiplier_delay=150, schedule="decay",
    ),
    # continuous actions (the gaussian head): the variance of the agent's own sampled noise
    "step": dict(
        LITERAL, constraint="actor", actor_variance="step", variance_critic="direct", variance_estimate="rollout",
        multiplier="normalised", lr_lambda=0.03, variance_ema=0.05, margin=0.25,
    ),
    # CVaR's bound through Chow et al.'s penalised critic; its penalty is lambda / alpha per unit
    # of shortfall, so lambda stays in [0, 1]
    "cvar": dict(
        LITERAL, variance_estimate="rollout", multiplier="normalised", lr_lambda=0.01, lambda_max=1.0,
        variance_ema=0.05,
    ),
    "literal": LITERAL,
}


FRONTIER_LAMBDAS = {"default": (0.0, 1.0, 3.0, 10.0, 30.0, 100.0), "noise": (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)}
"""``riskmarl frontier``'s multipliers by method: noise's lambda is the log of its inverse noise scale
(exp(-4) = 0.018; at 10 and above the policy is as good as deterministic)."""


def default_method(risk: str, action_head: str) -> str:
    """The method of an rc-maddpg configuration that names none: by its risk measure and head."""
    if risk == "cvar":
        return "cvar"
    return "step" if action_head == "gaussian" else "noise"
