"""The actor loss's risk terms (``constraint="actor"``): each one function, in a registry.

A term gives every agent's variance Lambda_i (A, B) at the replay batch from the actors' raw
outputs ``raw`` and the own-action noise ``noise`` (K, B, A, action_dim) the trainer drew; the
actor loss is then -Q_i + lambda_i Lambda_i (``risk.mean_variance_actor_loss``). Only the
agent's own action carries its gradient; the other agents' come from the replay batch.
``SAMPLES`` says how many own-action draws a term needs (``variance_samples`` = K, or 1).
"""

from __future__ import annotations

import jax

from riskmarl.algos import risk


def choice(tr, critics, x, others, raw, noise):
    """The variance of Q_i over agent i's own discrete choice, exactly (``risk.choice_variance``):
    the project's term, for the gumbel head."""
    return tr.choice_variance(critics["q"], x, others, raw)


def step(tr, critics, x, others, raw, noise):
    """Var_k Q_i(x, a_k) over K reparameterised samples of agent i's own action
    (``risk.action_variance``): the variance one step of its own noise adds, for any head."""
    q = jax.vmap(lambda n: tr.own_action_values(critics["q"], x, others, tr.act(raw, n, "sample")))(noise)
    return risk.action_variance(q)


def action(tr, critics, x, others, raw, noise):
    """W(x, a) - Q(x, a)^2 at the policy's sampled action (the paper read literally, docs/algorithm.md,
    "RC-MADDPG"); averaged over the agent's own noise it leaves out, and so rewards, the
    variance that noise causes."""
    own = tr.act(raw, noise[0], "sample")
    q, m = (tr.own_action_values(critics[name], x, others, own)[None] for name in ("q", "moment"))
    return tr.risk.measure.moments_variance(m, q)


TERMS = {"choice": choice, "step": step, "action": action}


def samples(name: str, variance_samples: int) -> int:
    """The own-action draws the term ``name`` takes per replay state."""
    return variance_samples if name == "step" else 1
