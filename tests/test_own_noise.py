"""``constraint="noise"``: the multiplier steers each agent's own action noise (docs/algorithm.md,
item 10 of "Beyond the paper"). Its scale lives in the actor (``actors[i]["noise"]``), so every
sample of the policy (behaviour, rollouts, evaluation) carries it; no gradient reaches it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl.algos import Config, Trainer, risk
from riskmarl.experiments import evaluate as ev

_FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
PROBE = dict(algo="rc-maddpg", method="noise", variance_ema=1.0, lr_lambda=1.0, multiplier_delay=0,
             rollout_states=8, rollout_samples=4, hidden=16, buffer_size=100, warmup=100)


def with_noise(actors, scales):
    """The actors with agent i's noise scale set to ``scales[i]``."""
    return tuple({**a, "noise": jnp.asarray(s, a["noise"].dtype)} for a, s in zip(actors, scales))


def test_the_multiplier_sets_each_agents_noise_scale():
    """After the multiplier's step each actor's noise scale is exp(-lambda_i) of its new
    lambda: a violated bound lowers it, a bound met with room raises it; the networks are
    untouched. Under the choice method (an actor term) the scale stays 1."""
    key = jax.random.PRNGKey(3)
    tr = Trainer(Config(**PROBE, delta=(1e-9, 1e9), lambda_init=(2.0, 2.0)))
    run = tr.init(jnp.int32(0))
    assert [float(a["noise"]) for a in run.actors] == [1.0, 1.0]  # MADDPG's policy until the first update
    new, metrics = jax.jit(tr.multiplier_step, compiler_options=_FAST_COMPILE)(run, key)
    lam = np.asarray(new.risk.lam)
    np.testing.assert_allclose(lam, [3.0, 1.0], rtol=1e-6)  # the full step up (violated) and down
    np.testing.assert_allclose([float(a["noise"]) for a in new.actors], np.exp(-lam), rtol=1e-6)
    for before, after in zip(run.actors, new.actors):
        jax.tree_util.tree_map(np.testing.assert_array_equal, before["layers"], after["layers"])
    choice = Trainer(Config(**{**PROBE, "method": "choice"}, delta=(1e-9, 1e9)))
    moved = jax.jit(choice.multiplier_step, compiler_options=_FAST_COMPILE)(choice.init(jnp.int32(0)), key)[0]
    assert [float(a["noise"]) for a in moved.actors] == [1.0, 1.0]
    np.testing.assert_allclose(np.asarray(risk.own_noise_scale(jnp.asarray([0.0, 1.0]))), [1.0, np.exp(-1.0)])


@pytest.mark.parametrize("head", ["gumbel", "gaussian"])
def test_a_zero_noise_scale_is_the_deterministic_action(head):
    """At scale 0 an agent's sampled action is its deterministic one (gumbel: softmax(logits);
    gaussian: its clipped mean) whatever the noise, while an agent at scale 1 still varies;
    with every agent at 0 the rollouts from one start state agree exactly, so the variance
    ``evaluate`` reports is 0 up to rounding."""
    tr = Trainer(Config(**PROBE, delta=(0.1,), action_head=head))
    run = tr.init(jnp.int32(0))
    obs = tr.env.observations(tr.env.reset_state(jax.random.PRNGKey(0)))
    half = with_noise(run.actors, (0.0, 1.0))
    acts = jax.vmap(lambda k: tr.policy(half, obs, k, "sample")[0])(jax.random.split(jax.random.PRNGKey(1), 8))
    raw = tr.actor_outputs(run.actors, obs)
    deterministic = jax.nn.softmax(raw[0]) if head == "gumbel" else jnp.clip(tr.head.mean_std(raw[0])[0], 0, 1)
    np.testing.assert_allclose(np.asarray(acts[:, 0]), np.broadcast_to(deterministic, acts[:, 0].shape), rtol=1e-6)
    assert np.ptp(np.asarray(acts[:, 1]), axis=0).max() > 1e-3
    still = with_noise(run.actors, (0.0, 0.0))
    returns = jax.jit(lambda actors: tr.rollout_returns(actors, jax.random.PRNGKey(2), 4, 3)[0])
    assert np.ptp(np.asarray(returns(still)), axis=1).max() == 0.0  # (states, rollouts, A): one return per state
    assert np.ptp(np.asarray(returns(run.actors)), axis=1).min() > 0.0

    def vor(actors):  # what ``evaluate`` reports
        runs = jax.tree_util.tree_map(lambda x: x[None], dataclasses.replace(run, actors=actors))
        summary, _ = ev.evaluate_runs(tr, runs, jax.random.PRNGKey(4), episodes=2, start_states=4, rollouts=3,
                                      continuing_steps=25)
        return np.asarray(summary["per_seed"]["vor"])[0]

    assert np.all(vor(still) <= 1e-9 * vor(run.actors))  # rounding alone


def test_the_cvar_bound_steers_the_noise_without_a_critic_of_its_own():
    """``--risk cvar --method noise``: the multiplier sees -CVaR_hat at the learned nu; no
    penalised critic and nothing tracked along the episode, as with a rollout actor term."""
    tr = Trainer(Config(algo="rc-maddpg", risk="cvar", method="noise", delta=(-5.0,), hidden=16, buffer_size=100,
                        warmup=100))
    run = tr.init(jnp.int32(0))
    assert tr.cfg.constraint == "noise" and tr.risk.term is None and tr.critic_names == ("q",)
    assert run.tracked is None and run.risk.measure.shape == (2,)
    new, metrics = jax.jit(tr.multiplier_step, compiler_options=_FAST_COMPILE)(run, jax.random.PRNGKey(0))
    np.testing.assert_allclose([float(a["noise"]) for a in new.actors], np.exp(-np.asarray(new.risk.lam)), rtol=1e-6)
