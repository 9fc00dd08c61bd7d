"""The Gaussian head (``--action-head gaussian``) end to end: it learns, its sampled actions
carry its noise wherever the policy's randomness is the quantity (rollouts, vor, the
variance terms), DDPG's targets and -Q term take its mean, and the variance term lowers the
variance its noise causes."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl.algos import Config, Trainer, risk

GAUSSIAN = dict(action_head="gaussian", dynamics="mpe2")
# XLA's cheapest compile, where a test's programs cost far more to compile than to run
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
# the step term on the previous defaults (the literal method) with the multiplier held
STEP_TERM = dict(algo="rc-maddpg", method="literal", constraint="actor", variance_critic="direct",
                 actor_variance="step", multiplier="fixed", delta=(0.0,))


def _with_lambda(run, lam):
    """``run`` with every multiplier at ``lam``."""
    return dataclasses.replace(run, risk=dataclasses.replace(run.risk, lam=jnp.full_like(run.risk.lam, lam)))


def test_learns_to_beat_a_random_policy():
    """1v1 mpe2, short: the good agent ends far closer to its goal than the untrained policy."""
    cfg = Config(**GAUSSIAN, episodes=600, buffer_size=20000, batch_size=256, warmup=2500, train_every=25)
    tr = Trainer(cfg)
    runs = jax.vmap(tr.init)(jnp.arange(1))
    _, _, out = jax.jit(tr.train_chunk, static_argnums=2, compiler_options=FAST_COMPILE)(runs, jnp.int32(0),
                                                                                        tr.total_rounds)
    ret = np.asarray(out["return_sum"])[:, 0, :] / np.maximum(np.asarray(out["episodes"])[:, 0], 1)[:, None]
    before, after = ret[:100, 1].mean(), ret[-100:, 1].mean()  # 100 rounds = 100 episodes at train_every 25
    assert before < -20, before
    assert after > before + 10, (before, after)


def test_sampled_actions_carry_the_noise_and_ddpg_takes_the_mean():
    tr = Trainer(Config(**GAUSSIAN, exploration_std=0.1))
    run = jax.jit(tr.init)(0)
    obs = tr.env.observations(tr.env.reset_state(jax.random.PRNGKey(1)))
    keys = jax.random.split(jax.random.PRNGKey(2), 2000)
    samples = jax.jit(jax.vmap(lambda k: tr.policy(run.actors, obs, k, "sample")[0]),
                      compiler_options=FAST_COMPILE)(keys)
    mean = tr.policy(run.actors, obs, keys[0], "ddpg")[0]
    np.testing.assert_allclose(samples.mean(0), mean, atol=0.01)  # an untrained mean is inside [0, 1]
    np.testing.assert_allclose(samples.std(0), 0.1, rtol=0.1)
    # DDPG takes the gaussian head's greedy action (the mean), and the gumbel head's sample
    np.testing.assert_array_equal(mean, tr.policy(run.actors, obs, keys[1], "argmax")[0])
    assert not np.allclose(mean, tr.policy(run.actors, obs, keys[0], "sample")[0])
    gumbel = Trainer(Config())
    g_run = jax.jit(gumbel.init)(0)
    g_obs = gumbel.env.observations(gumbel.env.reset_state(jax.random.PRNGKey(1)))
    np.testing.assert_array_equal(gumbel.policy(g_run.actors, g_obs, keys[0], "ddpg")[0],
                                  gumbel.policy(g_run.actors, g_obs, keys[0], "sample")[0])
    assert not np.array_equal(gumbel.policy(g_run.actors, g_obs, keys[0], "ddpg")[0],
                              gumbel.policy(g_run.actors, g_obs, keys[0], "argmax")[0])
    # rollouts: the stochastic policy's vor > 0, the mean's exactly 0 (the environment has no noise)
    vor = jax.jit(tr.rollout_start_state_variance, static_argnums=(2, 3, 4), compiler_options=FAST_COMPILE)
    assert np.all(np.asarray(vor(run.actors, jax.random.PRNGKey(3), 64, 8, "sample")) > 0)
    np.testing.assert_array_equal(np.asarray(vor(run.actors, jax.random.PRNGKey(3), 64, 8, "argmax")), 0.0)


def test_the_step_term_lowers_the_variance_its_noise_causes():
    """Actor steps alone on one replay batch with the critics held: with lambda = 100 the
    variance of Q over the agent's own sampled actions (the ``step`` term) ends lower than where
    lambda = 0 takes it, for every agent (a head whose samples were its mean would have no such
    variance; at lambda = 0 it falls too, as the means move to where the clip cuts the noise)."""
    cfg = Config(**GAUSSIAN, **STEP_TERM, lambda_max=100.0, exploration_std=0.3, batch_size=128, warmup=200,
                 buffer_size=1000, variance_samples=8)
    tr = Trainer(cfg)
    run = jax.jit(tr.init)(0)
    collect = jax.jit(tr.collect, compiler_options=FAST_COMPILE)
    run, _ = collect(collect(collect(run)[0])[0])
    batch = tr.sample_batch(run, jax.random.PRNGKey(4))

    def step_variance(actors):  # (A,)
        own = jax.vmap(lambda k: tr.policy(actors, batch.obs, k, "sample")[0])(
            jax.random.split(jax.random.PRNGKey(5), 64))
        q = jax.vmap(lambda a: tr.own_action_values(run.critics["q"], batch.x, batch.actions, a))(own)
        return risk.action_variance(q).mean(-1)

    @functools.partial(jax.jit, compiler_options=FAST_COMPILE)
    def after(lam):
        start = _with_lambda(run, lam)
        end, _ = jax.lax.scan(lambda r, k: (tr.actor_step(r, batch, k)[0], None), start,
                              jax.random.split(jax.random.PRNGKey(6), 50))
        return step_variance(end.actors)

    start = np.asarray(step_variance(run.actors))
    free, penalised = np.asarray(after(0.0)), np.asarray(after(100.0))
    assert np.all(start > 0)
    assert np.all(penalised < 0.9 * free), (start, free, penalised)


def test_a_learned_std_lets_a_held_multiplier_lower_vor():
    """End to end: trained from scratch with the multiplier held at 30, a head with a learned
    std ends with far less vor (Monte Carlo, every agent) than the same run at 0, its noise
    lowered; at 0 the std stays where it starts (exploration_std)."""
    tr = Trainer(Config(**GAUSSIAN, **STEP_TERM, gaussian_std="learned", lambda_max=100.0, episodes=120,
                        buffer_size=10000, batch_size=128, warmup=500, train_every=25, hidden=16,
                        variance_samples=4))
    obs = tr.env.observations(tr.env.reset_state(jax.random.PRNGKey(1)))

    @functools.partial(jax.jit, compiler_options=FAST_COMPILE)
    def trained(lam):  # one program for both: the held multiplier is the run's lam
        runs = jax.vmap(tr.init)(jnp.arange(1))
        runs = tr.train_chunk(_with_lambda(runs, lam), jnp.int32(0), tr.total_rounds)[0]
        actors = jax.tree_util.tree_map(lambda x: x[0], runs.actors)
        vor = tr.rollout_start_state_variance(actors, jax.random.PRNGKey(9), 128, 8)
        return vor, jnp.stack([jnp.mean(tr.head.mean_std(out)[1]) for out in tr.actor_outputs(actors, obs)])

    (vor_free, std_free), (vor_held, std_held) = (tuple(map(np.asarray, trained(lam))) for lam in (0.0, 30.0))
    assert np.all(vor_free > 0)
    np.testing.assert_allclose(std_free, 0.1, rtol=0.3)
    assert np.all(vor_held < 0.5 * vor_free), (vor_free, vor_held)
    assert np.all(std_held < 0.5 * std_free), (std_free, std_held)


def test_the_command_line_refuses_the_gaussian_head_with_the_classic_dynamics(tmp_path, capsys):
    """Its help says to use it with mpe2: with the classic dynamics, exit 2 and one sentence, nothing written."""
    from riskmarl.cli import main

    out = tmp_path / "run"
    assert main(["train", "--action-head", "gaussian", "--episodes", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--action-head gaussian needs --dynamics mpe2" in err and "Traceback" not in err
    assert not out.exists()
