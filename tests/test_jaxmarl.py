"""JaxMARL's MPE tasks through riskmarl.envs.jaxmarl: the environment interface (with the built-in
tasks beside them), simple_push against our Keep-Away (mpe2) step by step, refusals with one
message, and a tiny RC-MADDPG run and its evaluation on simple_spread, which has no adversaries."""

import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tyro

from riskmarl import envs
from riskmarl.algos import Config, Trainer
from riskmarl.cli import main
from riskmarl.envs import KeepAway
from riskmarl.envs import jaxmarl as adapter
from riskmarl.errors import UsageError
from riskmarl.experiments.eval_stats import summarise_returns, team_members, team_returns
from riskmarl.experiments.evaluate import EvalSettings
from riskmarl.experiments.protocol import resolve
from riskmarl.options import TrainConfig

# one worker: its tests share the JaxMARL import (seconds) and each task's determinism check
pytestmark = pytest.mark.xdist_group("jaxmarl")

PUSH, SPREAD = "jaxmarl:MPE_simple_push_v3", "jaxmarl:MPE_simple_spread_v3"
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
ENVS = [KeepAway(1, 2), PUSH]  # a built-in task and the adapter (simple_spread's are below)


def _env(env):
    return envs.make(env) if isinstance(env, str) else env


@pytest.mark.parametrize("env", ENVS, ids=lambda e: e if isinstance(e, str) else e.name)
def test_environment_interface(env):
    """What the trainer and evaluation need of an Environment, the built-in tasks and the adapter
    alike: sizes, dtypes, rewards recomputed from the state, episodes of max_steps with auto-reset,
    jit and vmap (one episode and a step of a batch, in one program)."""
    env = _env(env)
    A, T = env.n_agents, env.max_steps
    assert len(env.agent_names) == A == len(env.obs_dims) and 0 <= env.n_adversaries < A and env.deterministic
    actions = jax.random.uniform(jax.random.PRNGKey(1), (T, A, env.action_dim))
    keys = jax.random.split(jax.random.PRNGKey(2), T)

    def episode(key):
        obs, state = env.reset(key)

        def one(state, xs):
            k, a = xs
            obs, new, rewards, done, info = env.step(k, state, a)
            recomputed = env.rewards(env.physics_step(state, a))  # as the replay does
            return new, (obs, rewards, recomputed, done, info["final_state"].t)

        last, out = jax.lax.scan(one, state, (keys, actions))
        batch = jax.vmap(env.reset_state)(keys[:4])
        return obs, state, last, env.reset_state(keys[-1]), out, jax.vmap(env.step_to)(batch, batch, actions[:4])

    run = jax.jit(episode, compiler_options=FAST_COMPILE)
    obs0, state, last, fresh, (obs, rewards, recomputed, done, final_t), batched = run(jax.random.PRNGKey(0))
    assert [o.shape for o in obs0] == [(d,) for d in env.obs_dims] and all(o.dtype == jnp.float32 for o in obs)
    assert state.t.dtype == jnp.int32 and int(state.t) == 0
    assert rewards.shape == (T, A) and rewards.dtype == jnp.float32 and done.shape == (T,)
    np.testing.assert_array_equal(rewards, recomputed)
    assert np.flatnonzero(done).tolist() == [T - 1] and final_t.tolist() == list(range(1, T + 1))
    for x, y in zip(jax.tree_util.tree_leaves(last), jax.tree_util.tree_leaves(fresh)):  # the next episode's start
        np.testing.assert_array_equal(x, y)
    assert batched[2].shape == (4, A) and [o.shape for o in batched[0]] == [(4, d) for d in env.obs_dims]


def test_agents_in_riskmarls_order():
    push, spread = envs.make(PUSH), envs.make(SPREAD)
    assert (push.agent_names, push.n_adversaries, push.obs_dims, push.action_dim) == (
        ("adversary_0", "agent_0"), 1, (8, 19), 5)
    assert (spread.agent_names, spread.n_adversaries, spread.max_steps) == (("agent_0", "agent_1", "agent_2"), 0, 25)
    assert envs.make(PUSH) == push and envs.counts(SPREAD) == (0, 3) and envs.title(SPREAD) == "JaxMARL MPE_simple_spread_v3"


def test_simple_push_is_our_keepaway_mpe2():
    """From the same 32 states (half with the agents overlapping, all moving) and joint actions, 25
    steps of JaxMARL's simple_push and of KeepAway(1, 1, "mpe2") agree within float32 drift
    (measured: 1.2e-7 in positions and velocities, 2.4e-7 in rewards, 1.8e-7 in observations;
    docs/environment.md, "JaxMARL's MPE tasks")."""
    ours, theirs = KeepAway(1, 1, "mpe2"), envs.make(PUSH)
    E, T = 32, 25
    rng = np.random.default_rng(0)
    touch = rng.uniform(-0.08, 0.08, (E // 2, 2))  # half the episodes start touching: contact forces
    vel, actions = rng.uniform(-1, 1, (E, 2, 2)), rng.uniform(0, 1, (T, E, 2, 5)).astype(np.float32)

    def rollout(env, state):
        def one(state, a):
            state = jax.vmap(env.physics_step)(state, a)
            return state, (state, jax.vmap(env.rewards)(state), jax.vmap(env.observations)(state))
        return jax.lax.scan(one, state, actions)[1]

    def both(keys):  # one program: eager vmaps of JaxMARL's functions compile op by op
        start = jax.vmap(ours.reset_state)(keys)
        pos = start.agent_pos.at[: E // 2, 1].set(start.agent_pos[: E // 2, 0] + touch)
        start = ours.make_state(pos, start.landmark_pos, start.goal, vel)
        template = jax.vmap(theirs.reset_state)(keys)
        inner = template.inner.replace(p_pos=jnp.concatenate([start.agent_pos, start.landmark_pos], axis=1),
                                       p_vel=jnp.concatenate([start.agent_vel, jnp.zeros_like(start.landmark_pos)], 1),
                                       goal=start.goal)
        their_start = adapter.JaxMARLState(inner, template.reward, start.t)
        at_start = jax.vmap(ours.observations)(start), jax.vmap(theirs.observations)(their_start)
        return rollout(ours, start), rollout(theirs, their_start), at_start, jax.vmap(ours.contact_forces)(pos)

    run = jax.jit(both, compiler_options=FAST_COMPILE)
    ((s, r, o), (s2, r2, o2), (o0, o0_theirs), contact) = run(jax.random.split(jax.random.PRNGKey(0), E))
    gap = lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b))))  # noqa: E731
    assert gap(s.agent_pos, s2.inner.p_pos[:, :, :2]) < 2e-6 and gap(s.agent_vel, s2.inner.p_vel[:, :, :2]) < 2e-6
    assert gap(r, r2) < 2e-6 and max(gap(a, b) for a, b in zip(o, o2)) < 2e-6
    assert max(gap(a, b) for a, b in zip(o0, o0_theirs)) == 0
    assert float(jnp.abs(contact).max()) > 0.1  # the contacts were tested


@pytest.mark.parametrize("args,message", [
    (["--task", "jaxmarl:MPE_simple_facmac_v1"], "step is random given the state and joint action"),
    (["--task", "jaxmarl:SMAX"], "is not one of JaxMARL's MPE tasks"),
    (["--task", "jaxmarl:MPE_nope"], "unknown JaxMARL task 'MPE_nope'; its MPE tasks: MPE_simple_v3"),
    (["--task", "simple_push"], "unknown --task 'simple_push'; allowed: keepaway, .*jaxmarl:<name>"),
    (["--task", SPREAD, "--adversaries", "1"], "has 0 adversaries and 3 good agents .* give --adversaries 0 --good 3"),
    (["--task", SPREAD, "--algo", "rc-maddpg"], "--delta needs 1 value or 3 .*got 0: .*no default"),
])
def test_bad_tasks_are_one_message_and_exit_2(args, message, tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "run"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert re.search(message, err), err


def test_without_jaxmarl_the_message_says_how_to_install(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "jaxmarl", None)  # import jaxmarl raises ImportError
    monkeypatch.setattr(adapter, "jaxmarl_env", adapter.jaxmarl_env.__wrapped__)  # past the cache
    assert main(["train", "--out", str(tmp_path / "run"), "--task", "jaxmarl:MPE_simple_tag_v3"]) == 2
    assert "needs the JaxMARL package: pip install 'riskmarl[jaxmarl]'" in capsys.readouterr().err


def test_the_command_line_takes_the_tasks_counts(capsys):
    parse = lambda *a: tyro.cli(TrainConfig, args=list(a)).config()  # noqa: E731
    cfg = parse("--task", SPREAD)
    assert (cfg.task, cfg.adversaries, cfg.good) == (SPREAD, 0, 3)
    assert (parse("--task", PUSH, "--adversaries", "1").adversaries, parse().adversaries, parse().good) == (1, 1, 1)
    with pytest.raises(SystemExit):
        tyro.cli(TrainConfig, args=["--help"])
    assert "jaxmarl:NAME" in capsys.readouterr().out


def test_a_reproduction_runs_the_tasks_own_counts():
    assert resolve("tiny", {"task": SPREAD}).scenarios == ((0, 3),)
    assert resolve("tiny", {"task": SPREAD, "scenarios": ("0,3",)}).scenarios == ((0, 3),)
    with pytest.raises(UsageError, match="its only scenario is 0,3; leave --scenarios out"):
        resolve("tiny", {"task": SPREAD, "scenarios": ("1,1",)})


def test_teams_without_adversaries():
    returns = np.arange(6.0).reshape(2, 3)
    assert team_members(0, 3) == {"good": [0, 1, 2]} and team_members(1, 3) == {"adversaries": [0], "good": [1, 2]}
    np.testing.assert_array_equal(team_returns(returns, team_members(0, 3)), [[3.0], [12.0]])
    np.testing.assert_array_equal(team_returns(returns, team_members(1, 3)), [[0.0, 3.0], [3.0, 9.0]])


def test_simple_spread_trains_and_reports_its_one_team():
    """On a task without adversaries, MADDPG's whole training program traces (shapes, dtypes,
    loop carries; compiling and running it, as docs/results.md did, costs a minute here), and
    an RC-MADDPG evaluation's summary reports the good team alone, each agent's delta and the
    seeds within it."""
    small = dict(task=SPREAD, adversaries=0, good=3, episodes=40, seeds=2, buffer_size=1000, warmup=250,
                 batch_size=16, hidden=8, train_every=25)
    tr = Trainer(Config(**small))
    runs = jax.eval_shape(jax.vmap(tr.init), jnp.arange(2))
    runs, _, out = jax.eval_shape(lambda r: tr.train_chunk(r, jnp.int32(0), 2), runs)
    assert out["actor_loss"].shape == (2, 2, 3) and runs.env_state.reward.shape == (2, 3)
    tr = Trainer(Config(**small, algo="rc-maddpg", delta=(0.5,)))
    rng = np.random.default_rng(0)  # the raw returns of an evaluation (simulate_returns' shapes)
    raw = {"seeds": np.arange(2), **{k: rng.normal(size=(2, 6, 3)) for k in ("returns_undiscounted", "returns_discounted")},
           **{k: rng.normal(size=(2, 4, 3, 3)) for k in ("vor_returns", "vor_continuing_returns")}}
    summary = summarise_returns(tr, raw, EvalSettings(episodes=6, start_states=4, rollouts=3))
    assert summary["agents"] == ["agent_0", "agent_1", "agent_2"] and summary["teams"] == ["good"]
    assert summary["team_members"] == {"good": [0, 1, 2]} and summary["delta"] == [0.5] * 3
    assert np.shape(summary["satisfied"]) == (2, 3) and len(summary["mean_ci"]["return_mean"]["teams"]) == 1
