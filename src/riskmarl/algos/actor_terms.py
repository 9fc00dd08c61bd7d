"""The actor loss's risk terms (``constraint="actor"``): each one function, in a registry.

A term gives every agent's risk Lambda_i, (A, B) at the replay batch or (A, 1) at the start
states, and the actor loss is then -Q_i + lambda_i Lambda_i (``risk.mean_variance_actor_loss``).
Its arguments: the trainer, the run, the actors being differentiated, the critics, the critics'
input ``x`` and actions ``others`` of the replay batch, the actors' raw outputs ``raw`` there,
the own-action noise ``noise`` (K, B, A, action_dim) the trainer drew, and a key for rollouts.
Each term's gradient reaches agent i's own actor alone: the critic terms change only agent i's
action, the rollout terms hold the others' actors fixed. ``SAMPLES`` says how many own-action
draws a term needs (``variance_samples`` = K, or 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from riskmarl.algos import risk


def choice(tr, run, actors, critics, x, others, raw, noise, key):
    """The variance of Q_i over agent i's own discrete choice, exactly (``risk.choice_variance``):
    the project's term, for the gumbel head."""
    return tr.choice_variance(critics["q"], x, others, raw)


def step(tr, run, actors, critics, x, others, raw, noise, key):
    """Var_k Q_i(x, a_k) over K reparameterised samples of agent i's own action
    (``risk.action_variance``): the variance one step of its own noise adds, for any head."""
    q = jax.vmap(lambda n: tr.own_action_values(critics["q"], x, others, tr.act(raw, n, "sample")))(noise)
    return risk.action_variance(q)


def action(tr, run, actors, critics, x, others, raw, noise, key):
    """W(x, a) - Q(x, a)^2 at the policy's sampled action (the paper read literally, docs/algorithm.md,
    "RC-MADDPG"); averaged over the agent's own noise it leaves out, and so rewards, the
    variance that noise causes."""
    own = tr.act(raw, noise[0], "sample")
    q, m = (tr.own_action_values(critics[name], x, others, own)[None] for name in ("q", "moment"))
    return tr.risk.measure.moments_variance(m, q)


def pathwise(tr, run, actors, critics, x, others, raw, noise, key):
    """The measure's own Monte Carlo estimate (``of_returns``: Lambda_hat_i(s0), or -CVaR_hat_i)
    over ``term_states`` x ``term_rollouts`` fresh rollouts, differentiated through the
    simulator and the reparameterised action noise (first order). Agent i's rollouts are
    the same draws as the others' with the others' actors held fixed, so its gradient reaches
    its own actor alone; no critic enters."""
    c = tr.cfg
    fixed = [jax.lax.stop_gradient(a) for a in actors]
    own = []
    for i in range(c.n_agents):
        mixed = tuple(actors[j] if j == i else fixed[j] for j in range(c.n_agents))
        returns = tr.rollout_returns(mixed, key, c.term_states, c.term_rollouts)[0]
        own.append(tr.risk.measure.of_returns(run, returns)[i])
    return jnp.stack(own)[:, None]


def likelihood(tr, run, actors, critics, x, others, raw, noise, key):
    """The same estimate with the likelihood ratio's gradient (zeroth order; Tamar et al. 2012):
    mean over the rollouts of the measure's leave-one-out weight times the score of agent i's
    own sampled actions (``score_weights``, ``rollout(scored=True)``). Its value is the
    estimate; its gradient needs no derivative of the simulator or the rewards."""
    c = tr.cfg
    # a scored rollout's returns carry no gradient: only ``score`` reaches the actors
    returns, _, _, score = tr.rollout_returns(actors, key, c.term_states, c.term_rollouts, scored=True)
    value = tr.risk.measure.of_returns(run, returns)
    surrogate = jnp.mean(tr.risk.measure.score_weights(run, returns) * score, axis=(0, 1))  # its gradient: the estimator
    return (value + surrogate - jax.lax.stop_gradient(surrogate))[:, None]


TERMS = {"choice": choice, "step": step, "action": action, "pathwise": pathwise, "likelihood": likelihood}
ROLLOUT_TERMS = ("pathwise", "likelihood")
"""The terms that need no critic: they differentiate the measure's own Monte Carlo estimate
(and so serve CVaR in the actor loss too)."""


def samples(name: str, variance_samples: int) -> int:
    """The own-action draws the term ``name`` takes per replay state."""
    return variance_samples if name == "step" else 1
