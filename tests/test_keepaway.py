"""The JAX Keep-Away environment against the recorded references and its own contract."""

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from conftest import fixture_dir
from reference import check_replay, env_for, numpy_replay, replay
from riskmarl.envs.keepaway import KeepAway

FIXTURE_FILES = sorted(fixture_dir().glob("*.npz"))
SCENARIOS = [(1, 1), (1, 2), (2, 1), (2, 2)]


def test_fixtures_exist():
    assert FIXTURE_FILES, f"no reference trajectories found in {fixture_dir()}"


@pytest.mark.parametrize("path", FIXTURE_FILES[:4], ids=[p.stem for p in FIXTURE_FILES[:4]])
def test_the_numpy_reference_is_the_recording(path):
    """The float32 bounds come from a numpy copy of the formulas: in float64 it must be exact."""
    data = np.load(path)
    for name, value in numpy_replay(data, np.float64).items():
        np.testing.assert_allclose(value, data[name], rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize("path", FIXTURE_FILES, ids=[p.stem for p in FIXTURE_FILES])
def test_replays_reference_trajectory(path, precision, request):
    if precision == "float64":
        request.getfixturevalue("x64")
    data = np.load(path)
    check_replay(env_for(data), data, precision, path.name)


@pytest.mark.parametrize("path", FIXTURE_FILES[:1])
def test_replay_detects_wrong_dynamics(path, x64):
    """The replay test has teeth: the other integration order misses by far."""
    data = np.load(path)
    env = env_for(data)
    other = KeepAway(env.n_adversaries, env.n_good, "mpe2" if env.dynamics == "classic" else "classic")
    acts = data["actions"]
    if env.action_form == "discrete":
        acts = np.eye(5)[acts]
    got = replay(other, {**dict(data), "actions": acts})
    assert np.max(np.abs(got["agent_pos"] - data["agent_pos"])) > 0.1


@pytest.mark.parametrize("dynamics", ["classic", "mpe2"])
def test_coincident_agents_give_no_nan(dynamics):
    env = KeepAway(2, 2, dynamics)
    pos = jnp.array([[0.3, 0.3], [0.3, 0.3], [-0.2, 0.1], [-0.2, 0.1]])
    state = env.make_state(pos, jnp.array([[0.5, 0.5], [-0.5, -0.5]]), 1)
    for _ in range(3):
        state = env.physics_step(state, jnp.full((4, 5), 0.2))
        for x in (state.agent_pos, state.agent_vel, env.rewards(state), *env.observations(state)):
            assert np.all(np.isfinite(np.asarray(x)))
    grad = jax.grad(lambda p: jnp.sum(env.contact_forces(p)))(pos)
    assert np.all(np.isfinite(np.asarray(grad)))


def test_overlapping_agents_repel():
    env = KeepAway(1, 1)
    pos = jnp.array([[0.0, 0.0], [0.05, 0.0]])
    f = np.asarray(env.contact_forces(pos))
    assert f[0, 0] < -1.0 and f[1, 0] > 1.0 and np.allclose(f[0], -f[1])


@pytest.mark.parametrize("n,m", SCENARIOS + [(3, 4)])
@pytest.mark.parametrize("dynamics,form", [("classic", "vector"), ("mpe2", "vector"), ("mpe2", "discrete")])
def test_spaces_match_arrays(n, m, dynamics, form):
    env = KeepAway(n, m, dynamics, form)
    key = jax.random.PRNGKey(0)
    obs, state = env.reset(key)
    assert len(obs) == n + m == len(env.agent_names)
    for i, o in enumerate(obs):
        space = env.observation_space(i)
        assert o.shape == space.shape, (i, o.shape, space.shape)
        assert space.contains(np.asarray(o, np.float32))
    action = np.stack([env.action_space(i).sample() for i in range(n + m)])
    obs, state, rewards, done, _ = env.step(key, state, jnp.asarray(action))
    assert rewards.shape == (n + m,) and done.shape == ()
    assert [o.shape[0] for o in obs] == [6 + 2 * (n + m - 1)] * n + [17 + 2 * (n + m - 1)] * m


def test_episode_is_25_steps_then_auto_reset():
    env = KeepAway(1, 2)
    obs, state = env.reset(jax.random.PRNGKey(1))
    step = jax.jit(env.step)
    dones = []
    for t in range(50):
        obs, new, rewards, done, info = step(jax.random.PRNGKey(100 + t), state, jnp.full((3, 5), 0.2))
        dones.append(bool(done))
        if done:
            assert int(new.t) == 0 and int(info["final_state"].t) == 25
            np.testing.assert_array_equal(np.asarray(new.agent_vel), 0.0)
            fresh = env.reset_state(jax.random.PRNGKey(100 + t))
            np.testing.assert_array_equal(np.asarray(new.agent_pos), np.asarray(fresh.agent_pos))
        else:
            assert int(new.t) == t % 25 + 1
        state = new
    assert [i for i, d in enumerate(dones) if d] == [24, 49]


def test_reset_distribution():
    env = KeepAway(2, 2)
    states = jax.vmap(env.reset_state)(jax.random.split(jax.random.PRNGKey(3), 4000))
    pos = np.asarray(states.agent_pos)
    assert pos.min() >= -1 and pos.max() <= 1 and abs(pos.mean()) < 0.03
    assert 0.45 < np.asarray(states.goal).mean() < 0.55
    np.testing.assert_array_equal(np.asarray(states.agent_vel), 0.0)


def test_jit_vmap_and_dtypes(x64):
    env = KeepAway(2, 1)
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    obs, state = jax.vmap(env.reset)(keys)
    assert state.agent_pos.dtype == jnp.float64 and obs[0].shape == (8, 10)
    acts = jnp.full((8, 3, 5), 0.2)
    obs, state, r, d, _ = jax.jit(jax.vmap(env.step))(keys, state, acts)
    assert r.shape == (8, 3) and r.dtype == jnp.float64


def test_float32_by_default():
    env = KeepAway(1, 1)
    obs, state = env.reset(jax.random.PRNGKey(0))
    assert state.agent_pos.dtype == jnp.float32 and obs[1].dtype == jnp.float32


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(n_adversaries=0), "n_adversaries must be an integer >= 1"),
        (dict(n_good=-1), "n_good must be an integer >= 1"),
        (dict(n_good=1.5), "n_good must be an integer >= 1"),
        (dict(n_adversaries=True), "n_adversaries must be an integer >= 1"),
        (dict(dynamics="vmas"), "unknown dynamics 'vmas'; allowed: classic, mpe2"),
        (dict(action_form="discrete"), "not available for dynamics 'classic'; allowed: vector"),
        (dict(dynamics="mpe2", action_form="onehot"), "allowed: vector, discrete"),
    ],
)
def test_bad_arguments_say_what_is_allowed(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KeepAway(**kwargs)


def test_wrong_action_shape_is_explained():
    env = KeepAway(1, 2)
    _, state = env.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 5\)"):
        env.step(jax.random.PRNGKey(0), state, jnp.zeros((2, 5)))
    env = KeepAway(1, 1, "mpe2", "discrete")
    with pytest.raises(ValueError, match="integers 0..4"):
        env.step(jax.random.PRNGKey(0), env.reset(jax.random.PRNGKey(0))[1], jnp.zeros((2,)))
