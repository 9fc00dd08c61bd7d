"""The rollout actor terms (``actor_terms.pathwise``, ``likelihood``; docs/algorithm.md, "Beyond
the paper", item 9): the gradient of the measure's own Monte Carlo estimate, checked against
finite differences and each other, and reaching each agent's own actor alone."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from riskmarl.algos import actor_terms
from riskmarl.algos.config import Config
from riskmarl.algos.maddpg import Trainer
from riskmarl.envs import KeepAway

class StateStopped(KeepAway):
    """A broken variant: the actors see the state with its gradient stopped (no feedback of
    earlier actions through what later actions observe)."""

    def observations(self, state):
        return super().observations(jax.lax.stop_gradient(state))


def trainer(term: str, risk: str = "variance", steps: int = 25, states: int = 4, rollouts: int = 4, env=KeepAway):
    cfg = Config(algo="rc-maddpg", constraint="actor", actor_variance=term, risk=risk, dynamics="mpe2", hidden=8,
                 delta=(0.02,) if risk == "variance" else (-5.0,), episodes=400, warmup=1000,
                 term_states=states, term_rollouts=rollouts)
    tr = Trainer(cfg, env(1, 1, "mpe2", max_steps=steps))
    return tr, tr.init(3)


def term_of(tr, run, name: str):
    """The term as a function of the actors and the rollouts' key, (A,)."""
    f = actor_terms.TERMS[name]
    return lambda actors, key: f(tr, run, actors, None, None, None, None, None, key)[:, 0]


def flat_blocks(jacobian, i: int) -> list:
    """Row i (agent i's term) of the actors' jacobian (``jax.jacrev``), one flat array per actor's network."""
    return [ravel_pytree(jax.tree_util.tree_map(lambda x: x[i], block["layers"]))[0] for block in jacobian]


def with_actor(actors, i: int, layers):
    """The actors with agent i's network's parameters replaced by ``layers``."""
    return tuple({**a, "layers": layers} if j == i else a for j, a in enumerate(actors))


@pytest.mark.slow
@pytest.mark.parametrize("risk", ["variance", "cvar"])
def test_pathwise_gradient_equals_central_differences(x64, risk):
    """Float64, the noise held fixed, h = 1e-4: relative error below 1e-4 along a direction of
    each agent's own parameters, and exactly nothing for the other agent's; a broken variant
    (the gradient stopped through the state the actors see) fails the same check."""
    key, h = jax.random.PRNGKey(5), 1e-4
    tr, run = trainer("pathwise", risk)
    broken_tr, _ = trainer("pathwise", risk, env=StateStopped)
    f = jax.jit(term_of(tr, run, "pathwise"))
    jac, broken = (jax.jacrev(term_of(t, run, "pathwise"))(run.actors, key) for t in (tr, broken_tr))
    for i in range(2):
        flat, unravel = ravel_pytree(run.actors[i]["layers"])
        d = jax.random.normal(jax.random.PRNGKey(i), flat.shape, flat.dtype)
        d = d / jnp.linalg.norm(d)
        shifted = [f(with_actor(run.actors, i, unravel(flat + s * h * d)), key)[i] for s in (1, -1)]
        fd = float((shifted[0] - shifted[1]) / (2 * h))
        errors = [abs(float(flat_blocks(j, i)[i] @ d) - fd) / abs(fd) for j in (jac, broken)]
        assert errors[0] < 1e-4 <= errors[1], (risk, i, fd, errors)
        own, other = flat_blocks(jac, i)[i], flat_blocks(jac, i)[1 - i]
        assert np.abs(own).max() > 1e-6 and not np.any(other), "the other agent's actor receives agent i's term"
    if risk == "variance":  # the check can fail: every actor live in the same rollouts reaches the other's
        naive = jax.jacrev(lambda a: tr.risk.measure.of_returns(run, tr.rollout_returns(a, key, 4, 4)[0]))(run.actors)
        assert np.abs(flat_blocks(naive, 0)[1]).max() > 1e-6


def test_the_likelihood_ratio_reaches_the_own_actor_alone(x64):
    tr, run = trainer("likelihood")
    jac = jax.jacrev(term_of(tr, run, "likelihood"))(run.actors, jax.random.PRNGKey(7))
    for i in range(2):
        own, other = flat_blocks(jac, i)[i], flat_blocks(jac, i)[1 - i]
        assert np.abs(own).max() > 1e-6 and not np.any(other), i


@pytest.mark.slow
def test_likelihood_ratio_agrees_with_pathwise_on_a_smooth_task(x64):
    """Five steps from the start states (smooth: no contact yet): the two estimators' means along
    a direction of each agent's own parameters agree within their standard errors, and both are
    far from zero."""
    draws = 1024
    keys = jax.random.split(jax.random.PRNGKey(11), draws + 256)
    grads = []
    for name in ("pathwise", "likelihood"):
        tr, run = trainer(name, steps=5, states=8, rollouts=8)
        f = term_of(tr, run, name)
        # both agents' own gradients at once: each term reaches its own actor alone
        g = jax.jit(jax.vmap(jax.grad(lambda a, k: f(a, k).sum()), in_axes=(None, 0)))(run.actors, keys)
        grads.append([jax.vmap(lambda p: ravel_pytree(p)[0])(gi) for gi in g])
    for i in range(2):
        direction = grads[0][i][:256].mean(0)  # from draws the comparison does not use
        direction = direction / jnp.linalg.norm(direction)
        pw, lr = (np.asarray(g[i][256:] @ direction) for g in grads)
        se = [x.std(ddof=1) / np.sqrt(draws) for x in (pw, lr)]
        assert abs(lr.mean() - pw.mean()) < 4 * np.hypot(*se), (i, pw.mean(), lr.mean(), se)
        assert pw.mean() > 10 * se[0] and lr.mean() > 4 * se[1], (i, pw.mean(), lr.mean(), se)

