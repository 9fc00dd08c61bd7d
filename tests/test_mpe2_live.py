"""Live cross-check of ``dynamics="mpe2"`` against the installed mpe2 package (1v1, its only layout).

The recorded fixtures pin one mpe2 version; this test re-runs the same comparison
against whatever mpe2 is installed, from random start states (including overlapping
agents and nonzero velocities) put into mpe2's world the way its ``reset_world`` sets them.
mpe2 is a dev dependency: if it is missing this test errors rather than skips.
"""

import jax
import numpy as np
import pytest
from mpe2 import simple_push_v3

from riskmarl.envs.keepaway import ADVERSARY_COLOR, GOOD_BASE_COLOR, LANDMARK_COLORS, KeepAway

EPISODES = 6
STEPS = 25


def _random_start(rng: np.random.Generator, episode: int):
    pos = rng.uniform(-1, 1, (2, 2))
    landmarks = rng.uniform(-1, 1, (2, 2))
    goal = int(rng.integers(2))
    vel = np.zeros((2, 2)) if episode % 3 == 0 else rng.normal(0, 0.5, (2, 2))
    if episode % 2 == 0:  # overlapping start: contact forces act from the first step
        r, phi = rng.uniform(0.01, 0.09), rng.uniform(0, 2 * np.pi)
        pos[1] = pos[0] + r * np.array([np.cos(phi), np.sin(phi)])
    return pos, vel, landmarks, goal


def _load_state(world, pos, vel, landmarks, goal):
    """Overwrite mpe2's world with a start state, setting what its reset_world sets."""
    for i, agent in enumerate(world.agents):
        agent.state.p_pos = pos[i].copy()  # copies: mpe2 integrates in place
        agent.state.p_vel = vel[i].copy()
        agent.goal_a = world.landmarks[goal]
        agent.color = ADVERSARY_COLOR.copy() if agent.adversary else GOOD_BASE_COLOR + 0.5 * np.eye(3)[goal + 1]
    for k, landmark in enumerate(world.landmarks):
        np.testing.assert_array_equal(landmark.color, LANDMARK_COLORS[k])
        landmark.state.p_pos = landmarks[k].copy()


def _world_arrays(world):
    return (np.array([a.state.p_pos for a in world.agents]), np.array([a.state.p_vel for a in world.agents]))


@pytest.mark.parametrize("action_form", ["discrete", "vector"])
def test_matches_installed_mpe2(x64, action_form):
    rng = np.random.default_rng(20190513)
    continuous = action_form == "vector"
    ref = simple_push_v3.parallel_env(max_cycles=STEPS, continuous_actions=continuous)
    world = ref.unwrapped.world
    env = KeepAway(1, 1, dynamics="mpe2", action_form=action_form)
    names = list(env.agent_names)
    assert ref.possible_agents == names
    step = jax.jit(env.physics_step)
    observe = jax.jit(env.observations)

    def check(state, ref_obs, ref_rewards=None):
        pos, vel = _world_arrays(world)
        np.testing.assert_allclose(state.agent_pos, pos, rtol=0, atol=1e-9)
        np.testing.assert_allclose(state.agent_vel, vel, rtol=0, atol=1e-9)
        for name, o in zip(names, observe(state)):
            assert ref_obs[name].dtype == np.float32
            np.testing.assert_allclose(o, ref_obs[name], rtol=0, atol=1e-5)
        if ref_rewards is not None:
            np.testing.assert_allclose(env.rewards(state), [ref_rewards[n] for n in names], rtol=0, atol=1e-9)

    min_dist = np.inf
    for episode in range(EPISODES):
        ref.reset(seed=episode)
        pos, vel, landmarks, goal = _random_start(rng, episode)
        _load_state(world, pos, vel, landmarks, goal)
        state = env.make_state(pos, landmarks, goal, vel)
        check(state, {n: ref.unwrapped.observe(n) for n in names})
        for t in range(STEPS):
            if continuous:
                actions = rng.uniform(0, 1, (2, 5)).astype(np.float32)
            else:
                actions = rng.integers(0, 5, 2)
            obs, rewards, terms, truncs, _ = ref.step(dict(zip(names, actions)))
            state = step(state, actions)
            check(state, obs, rewards)
            assert not any(terms.values()) and all(truncs.values()) == (t == STEPS - 1)
            p = np.asarray(state.agent_pos)
            min_dist = min(min_dist, np.linalg.norm(p[0] - p[1]))
    assert min_dist < 0.1  # the contact force was exercised
