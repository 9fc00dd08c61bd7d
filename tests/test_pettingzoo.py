"""The PettingZoo front end: pettingzoo's own API and seed tests, episode contract, rendering."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from riskmarl.envs import PhysicalDeception, PredatorPrey
from riskmarl.envs.pettingzoo import KeepAwayParallelEnv, ParticleParallelEnv

CONFIGS = [
    dict(n_adversaries=1, n_good=1),
    dict(n_adversaries=1, n_good=2),
    dict(n_adversaries=2, n_good=1),
    dict(n_adversaries=2, n_good=2),
    dict(n_adversaries=1, n_good=1, dynamics="mpe2", action_form="discrete"),
    dict(n_adversaries=2, n_good=1, dynamics="mpe2", action_form="vector"),
]


def _ids(cfg):
    return f"{cfg.get('dynamics', 'classic')}-{cfg.get('action_form', 'vector')}-{cfg['n_adversaries']}v{cfg['n_good']}"


@pytest.mark.parametrize("cfg", CONFIGS, ids=_ids)
def test_pettingzoo_api_and_seed(cfg):
    _api_and_seed_tests(lambda: KeepAwayParallelEnv(**cfg))


def _api_and_seed_tests(make):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(make(), num_cycles=30)
        parallel_seed_test(make)
    complaints = [str(w.message) for w in caught if "pettingzoo" in w.filename]
    assert not complaints


@pytest.mark.parametrize("env", [PhysicalDeception(1, 3, "mpe2", "discrete"), PredatorPrey(2, 2, n_obstacles=1)],
                         ids=lambda e: e.name)
def test_other_tasks(env):
    """pettingzoo's API and seed tests, the task's names, spaces and episode length, and frames."""
    _api_and_seed_tests(lambda: ParticleParallelEnv(env))
    pz = ParticleParallelEnv(env, render_mode="rgb_array")
    assert pz.metadata["name"] == f"{env.name}_v0" and pz.possible_agents == list(env.agent_names)
    obs, _ = pz.reset(seed=2)
    first = pz.render()
    for t in range(env.max_steps):
        for a, o in obs.items():
            assert o.shape == (env.obs_dims[env.agent_names.index(a)],) and pz.observation_space(a).contains(o)
        obs, rew, term, trunc, _ = pz.step({a: pz.action_space(a).sample() for a in pz.agents})
        assert all(type(r) is float for r in rew.values()) and not any(term.values())
        assert all(trunc.values()) == (t == env.max_steps - 1)
    assert pz.agents == [] and first.shape == (400, 400, 3) and not np.array_equal(first, pz.render())


@pytest.mark.parametrize("cfg", [CONFIGS[3], CONFIGS[4]], ids=_ids)
def test_episode_contract(cfg):
    env = KeepAwayParallelEnv(**cfg)
    names = ["adversary_0", "adversary_1"][: cfg["n_adversaries"]] + ["agent_0", "agent_1"][: cfg["n_good"]]
    assert env.possible_agents == names
    obs, infos = env.reset(seed=3)
    assert set(obs) == set(infos) == set(names)
    for t in range(25):
        for a, o in obs.items():
            assert o.dtype == np.float32 and env.observation_space(a).contains(o)
        assert env.state().shape == env.state_space.shape
        obs, rew, term, trunc, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert all(type(r) is float for r in rew.values())
        assert not any(term.values())
        assert all(trunc.values()) == (t == 24) and any(trunc.values()) == (t == 24)
        for a in names[cfg["n_adversaries"]:]:  # good agent: reward = -|goal - self|, obs[2:4] = goal - self
            np.testing.assert_allclose(rew[a], -np.linalg.norm(obs[a][2:4]), rtol=1e-5, atol=1e-6)
    assert env.agents == []
    with pytest.raises(RuntimeError):
        env.step({})


def test_seeding():
    env = KeepAwayParallelEnv(2, 1)
    first = env.reset(seed=7)[0]
    again = env.reset(seed=7)[0]
    other = env.reset(seed=8)[0]
    for a in env.possible_agents:
        np.testing.assert_array_equal(first[a], again[a])
    assert not np.array_equal(first["agent_0"], other["agent_0"])
    unseeded = [KeepAwayParallelEnv(2, 1).reset()[0]["agent_0"] for _ in range(2)]
    assert not np.array_equal(*unseeded)


def test_action_checks():
    env = KeepAwayParallelEnv(dynamics="mpe2", action_form="discrete")
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step({"adversary_0": 5, "agent_0": 0})
    with pytest.raises(ValueError):
        env.step({"adversary_0": 0.5, "agent_0": 0})
    with pytest.raises(KeyError):
        env.step({"adversary_0": 0})
    env = KeepAwayParallelEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step({"adversary_0": np.zeros(4), "agent_0": np.zeros(5)})


def test_rgb_array():
    env = KeepAwayParallelEnv(2, 2, render_mode="rgb_array")
    env.reset(seed=1)
    first = env.render()
    env.step({a: env.action_space(a).sample() for a in env.agents})
    second = env.render()
    assert first.shape == (400, 400, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 20  # not blank: discs, labels, anti-aliasing
    assert not np.array_equal(first, second)
    assert KeepAwayParallelEnv().render() is None
