"""Physical Deception and Predator-Prey against their recorded references and mpe2's spaces, and their
own contract (the parts they share with Keep-Away are tested in tests/test_keepaway.py)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mpe2 import simple_adversary_v3, simple_tag_v4

from conftest import fixture_dir
from reference import as_one_hot, check_replay, env_for, numpy_replay, replay
from riskmarl import envs
from riskmarl.algos import Config, Trainer
from riskmarl.envs import PhysicalDeception, PredatorPrey
from riskmarl.errors import ConfigError

TASKS = ["physical-deception", "predator-prey"]
FIXTURE_FILES = sorted(p for task in TASKS for p in fixture_dir(task).glob("*.npz"))


def _id(path):
    return f"{path.parent.name}-{path.stem}"


@pytest.mark.parametrize("task", TASKS)
def test_fixtures_exist(task):
    assert len(list(fixture_dir(task).glob("*.npz"))) >= 6, f"no reference trajectories in {fixture_dir(task)}"


@pytest.mark.parametrize("path", FIXTURE_FILES, ids=[_id(p) for p in FIXTURE_FILES])
def test_the_numpy_reference_is_the_recording(path):
    """The float32 bounds come from a numpy copy of the formulas: in float64 it must be exact,
    and the recordings exercise what can go wrong (Predator-Prey: catches, contacts, the speed
    limits, the boundary penalty's three pieces)."""
    data = np.load(path)
    for name, value in numpy_replay(data, np.float64).items():
        np.testing.assert_allclose(value, data[name], rtol=0, atol=1e-12, err_msg=name)
    if path.parent.name == "predator_prey":
        n = int(data["n_adversaries"])
        assert data["rewards"][..., :n].max() >= 10  # catches
        speed = np.linalg.norm(data["agent_vel"], axis=-1)
        assert np.isclose(speed, data["agent_max_speed"], rtol=0, atol=1e-12).any()  # a clamped velocity
        prey = np.abs(data["agent_pos"][..., n:, :])
        assert ((prey >= 0.9) & (prey < 1)).any() and (prey >= 1).any()


@pytest.mark.parametrize("path", FIXTURE_FILES, ids=[_id(p) for p in FIXTURE_FILES])
def test_replays_reference_trajectory(path, x64):
    """float64, every file. mpe2's discrete files go as their one-hot continuous equivalent and share
    the continuous file's compiled replay (the discrete decoding is the same code as Keep-Away's,
    replayed from its discrete files and checked live in tests/test_mpe2_live.py)."""
    data = np.load(path)
    env = env_for(data)
    if env.action_form == "discrete":
        env, data = as_one_hot(env, data)
    check_replay(env, data, "float64", path.name)


# the layouts the scenario files ship (1 adversary vs 2; 3 vs 1 with 2 obstacles), classic (the paper's)
SHIPPED = [p for p in FIXTURE_FILES if p.stem in ("classic_vector_N1_M2", "classic_vector_N3_M1_L2")]


@pytest.mark.parametrize("path", SHIPPED, ids=[_id(p) for p in SHIPPED])
def test_replays_reference_trajectory_in_float32(path):
    """float32 (the trainer's), on the shipped layouts (a replay's compile costs seconds)."""
    data = np.load(path)
    check_replay(env_for(data), data, "float32", path.name)


@pytest.mark.parametrize("path", SHIPPED, ids=_id)
def test_replay_detects_wrong_physics(path, x64):
    """The replay test has teeth: the other variant's integration order misses by far (the actions
    re-signed, so that only the order differs; as float32, to share the mpe2 file's compiled replay).
    Physical Deception's two adversary rewards: test_physical_deception_rewards_and_observations."""
    data = dict(np.load(path))
    other = dataclasses.replace(env_for(data), dynamics="mpe2")
    got = replay(other, {**data, "actions": data["actions"][..., [0, 2, 1, 4, 3]].astype(np.float32)})
    assert np.max(np.abs(got["agent_pos"] - data["agent_pos"])) > 0.05


def _mpe2_env(env, continuous):
    if isinstance(env, PhysicalDeception):
        return simple_adversary_v3.parallel_env(N=env.n_good, continuous_actions=continuous)
    return simple_tag_v4.parallel_env(num_good=env.n_good, num_adversaries=env.n_adversaries,
                                      num_obstacles=env.n_obstacles, continuous_actions=continuous)


@pytest.mark.parametrize("env", [PhysicalDeception(1, m) for m in (1, 2, 3, 5)]
                         + [PredatorPrey(n, m, n_obstacles=k) for n, m, k in ((1, 1, 0), (1, 1, 1), (2, 3, 1),
                                                                              (3, 1, 2), (4, 2, 3))],
                         ids=lambda e: f"{e.name}-{e.n_adversaries}-{e.n_good}-{e.n_landmarks}")
def test_spaces_and_names_are_mpe2s(env):
    """Every count: the same agent names and gymnasium spaces as mpe2's own environment, and the
    arrays fit them (shapes traced, not computed: a Box (-inf, inf) constrains only the shape)."""
    obs = jax.eval_shape(lambda k: env.observations(env.reset_state(k)), jax.random.PRNGKey(0))
    assert [(o.shape, o.dtype) for o in obs] == [((d,), jnp.float32) for d in env.obs_dims]
    for continuous, form in ((False, "discrete"), (True, "vector")):
        ours = dataclasses.replace(env, dynamics="mpe2", action_form=form)
        ref = _mpe2_env(env, continuous)
        assert ref.possible_agents == list(ours.agent_names)
        for i, name in enumerate(ours.agent_names):
            assert ours.observation_space(i) == ref.observation_space(name), name
            assert ours.action_space(i) == ref.action_space(name), name


def test_bad_counts_are_config_errors():
    for make in (lambda: PhysicalDeception(2, 2), lambda: Trainer(Config(task="physical-deception", adversaries=2))):
        with pytest.raises(ConfigError, match="physical-deception has exactly 1 adversary"):
            make()
    with pytest.raises(ConfigError, match="n_obstacles must be an integer >= 0"):
        PredatorPrey(n_obstacles=-1)
    with pytest.raises(ConfigError, match="obstacles are only set in predator-prey"):
        envs.make("keepaway", 1, 1, obstacles=2)
    assert envs.make("predator-prey", 2, 1, "mpe2", 0).n_landmarks == 0
    assert {name: cls.name for name, cls in envs.TASKS.items()} == {n: n for n in ("keepaway", *TASKS)}


def test_reset_distributions():
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    pd = jax.jit(jax.vmap(PhysicalDeception(1, 3).reset_state))(keys)
    assert np.abs(np.asarray(pd.agent_pos)).max() <= 1 and np.abs(np.asarray(pd.landmark_pos)).max() <= 1
    np.testing.assert_allclose(np.bincount(np.asarray(pd.goal), minlength=3) / 4000, 1 / 3, atol=0.03)
    pp = jax.jit(jax.vmap(PredatorPrey(2, 2, n_obstacles=3).reset_state))(keys)
    obstacles = np.asarray(pp.landmark_pos)
    assert obstacles.max() <= 0.9 and obstacles.min() >= -0.9 and obstacles.max() > 0.89 and obstacles.min() < -0.89
    assert np.abs(np.asarray(pp.agent_pos)).max() > 0.99
    for states in (pd, pp):
        np.testing.assert_array_equal(np.asarray(states.agent_vel), 0.0)
        np.testing.assert_array_equal(np.asarray(states.t), 0)


def test_predator_prey_rewards_and_contacts():
    """Catches count for every adversary; a prey on an obstacle's centre or on another agent stays
    finite (the references give NaN); a prey far outside pays the capped penalty 10 per coordinate;
    no agent is faster than its limit."""
    env = PredatorPrey(2, 2, "mpe2", n_obstacles=1)

    @jax.jit
    def two_steps(state):
        rewards = env.rewards(state)
        for _ in range(2):  # mpe2 moves with the old velocity: a NaN force reaches positions at step 2
            state = env.physics_step(state, jnp.full((4, 5), 0.2))
        return rewards, state, env.rewards(state), env.observations(state)

    pos = jnp.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.0], [3.0, -2.5]])
    rewards, state, *readout = two_steps(env.make_state(pos, jnp.array([[3.0, -2.5]]), 2 * pos))
    np.testing.assert_allclose(rewards, [20.0, 20.0, -20.0, -20.0])
    for x in (state.agent_pos, state.agent_vel, *jax.tree_util.tree_leaves(readout)):
        assert np.all(np.isfinite(np.asarray(x)))
    speed = np.linalg.norm(np.asarray(state.agent_vel), axis=-1)
    assert np.all(speed <= np.asarray(env.max_speed) * (1 + 1e-6)) and np.any(speed > 0.99 * np.asarray(env.max_speed))


def test_physical_deception_rewards_and_observations():
    """The good agents share d_adv - min_j d_j; the adversary gets -d_adv (mpe2) or -d_adv^2
    (classic); only good agents observe the goal."""
    env = PhysicalDeception(1, 3, "mpe2")
    classic = dataclasses.replace(env, dynamics="classic")
    state = env.make_state([[-1.0, 0.0], [0.9, 0.0], [0.0, 0.5], [-1.0, -1.0]], [[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]], 1)
    rewards, classic_rewards, obs = jax.jit(lambda s: (env.rewards(s), classic.rewards(s), env.observations(s)))(state)
    # goal (1, 0): the adversary is 2 away, the closest good agent 0.1
    np.testing.assert_allclose(rewards, [-2.0, 1.9, 1.9, 1.9], rtol=1e-6)
    np.testing.assert_allclose(classic_rewards, [-4.0, 1.9, 1.9, 1.9], rtol=1e-6)
    np.testing.assert_allclose(obs[1][:2], [0.1, 0.0], atol=1e-6)  # goal - self
    np.testing.assert_allclose(obs[0][:6], [1.0, 1.0, 2.0, 0.0, 1.5, 0.5], atol=1e-6)  # no goal for the adversary
