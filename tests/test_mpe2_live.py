"""Live cross-check of ``dynamics="mpe2"`` against the installed mpe2 package: Keep-Away (1v1,
its only layout), Physical Deception and Predator-Prey.

The recorded fixtures pin one mpe2 version; these tests re-run the same comparison
against whatever mpe2 is installed, from random start states (including overlapping
agents and nonzero velocities) put into mpe2's world the way its ``reset_world`` sets them.
mpe2 is a dev dependency: if it is missing these tests error rather than skip.
"""

import jax
import numpy as np
import pytest
from mpe2 import simple_adversary_v3, simple_push_v3, simple_tag_v4

from reference import check_replay
from riskmarl.envs import PhysicalDeception, PredatorPrey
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


# ---------------------------------------------------------------------- Physical Deception, Predator-Prey
def _task_start(env, rng: np.random.Generator, episode: int):
    """A random start state that exercises what can go wrong: nonzero velocities (above the speed
    limits too) and, for Predator-Prey by ``episode % 4``, a prey inside the catch distance, an
    adversary and a prey overlapping an obstacle, the prey in the boundary-penalty band."""
    a, n = env.n_agents, env.n_adversaries
    while True:
        pos = rng.uniform(-1, 1, (a, 2))
        landmarks = rng.uniform(-1, 1, (env.n_landmarks, 2)) * (0.9 if isinstance(env, PredatorPrey) else 1.0)
        vel = np.zeros((a, 2)) if episode % 3 == 0 else rng.normal(0, 1.0, (a, 2))
        kind = episode % 4 if isinstance(env, PredatorPrey) else 0

        def around(centre, r_lo, r_hi):
            r, phi = rng.uniform(r_lo, r_hi), rng.uniform(0, 2 * np.pi)
            return centre + r * np.array([np.cos(phi), np.sin(phi)])

        if kind == 1:
            pos[n + rng.integers(env.n_good)] = around(pos[rng.integers(n)], 0.06, 0.124)
        elif kind == 2:
            for i in (rng.integers(n), n + rng.integers(env.n_good)):
                pos[i] = around(landmarks[rng.integers(env.n_landmarks)], 0.03, 0.2 + env.agent_size[i])
        elif kind == 3:
            pos[n:, 0] = rng.choice([-1, 1], env.n_good) * rng.uniform(0.9, 1.1, env.n_good)
        gaps = [np.linalg.norm(p - q) for i, p in enumerate(pos) for q in list(pos[i + 1:]) + list(landmarks)]
        if min(gaps) > 0.01:  # coinciding entities give NaN in mpe2
            return pos, vel, landmarks, int(rng.integers(env.n_landmarks))


def _mpe2_reference(env, continuous: bool):
    if isinstance(env, PhysicalDeception):
        return simple_adversary_v3.parallel_env(N=env.n_good, max_cycles=STEPS, continuous_actions=continuous)
    return simple_tag_v4.parallel_env(num_good=env.n_good, num_adversaries=env.n_adversaries,
                                      num_obstacles=env.n_obstacles, max_cycles=STEPS, continuous_actions=continuous)


def _record_mpe2(env, rng: np.random.Generator, episodes: int) -> dict:
    """Episodes of the installed mpe2 from random start states under random actions, half discrete
    and half continuous, in the format of the recorded fixtures (tests/data/<task>/README.md).
    Observations are mpe2's float64 ones (its API returns their float32 cast, checked here);
    discrete actions are stored as their one-hot continuous equivalent."""
    rec = {k: [] for k in ("agent_pos0", "agent_vel0", "landmark_pos", "goal", "actions", "agent_pos", "agent_vel",
                           "rewards", "obs", "obs_reset")}
    refs = [_mpe2_reference(env, continuous) for continuous in (False, True)]
    for e in range(episodes):
        continuous = e % 2 == 1
        ref = refs[continuous]
        ref.reset(seed=e)
        world, scenario, names = ref.unwrapped.world, ref.unwrapped.scenario, ref.possible_agents
        assert names == list(env.agent_names)
        pos, vel, landmarks, goal = _task_start(env, rng, e)
        for i, agent in enumerate(world.agents):  # copies: mpe2 integrates in place
            agent.state.p_pos, agent.state.p_vel = pos[i].copy(), vel[i].copy()
            if isinstance(env, PhysicalDeception):
                agent.goal_a = world.landmarks[goal]
        for k, landmark in enumerate(world.landmarks):
            landmark.state.p_pos = landmarks[k].copy()

        def observe():
            obs = [scenario.observation(agent, world) for agent in world.agents]
            for name, o in zip(names, obs):
                np.testing.assert_array_equal(ref.unwrapped.observe(name), o.astype(np.float32))
            return obs

        rec["obs_reset"].append(observe())
        for key, value in zip(("agent_pos0", "agent_vel0", "landmark_pos", "goal"), (pos, vel, landmarks, goal)):
            rec[key].append(value)
        episode = {k: [] for k in ("actions", "agent_pos", "agent_vel", "rewards", "obs")}
        for t in range(STEPS):
            if continuous:
                actions = rng.uniform(0, 1, (env.n_agents, 5)).astype(np.float32)
            else:
                actions = rng.integers(0, 5, env.n_agents)
            _, rewards, terms, truncs, _ = ref.step(dict(zip(names, actions)))
            assert not any(terms.values()) and all(truncs.values()) == (t == STEPS - 1)
            p, v = _world_arrays(world)
            for key, value in zip(episode, (actions if continuous else np.eye(5, dtype=np.float32)[actions], p, v,
                                            [rewards[n] for n in names], observe())):
                episode[key].append(value)
        for key, value in episode.items():
            rec[key].append(value)
    n = env.n_adversaries
    out = {k: np.array(v) for k, v in rec.items() if not k.startswith("obs")}
    if isinstance(env, PredatorPrey):
        del out["goal"]  # no goal landmark
    for suffix, obs in (("", np.array(rec["obs"], dtype=object)), ("_reset", np.array(rec["obs_reset"], dtype=object))):
        out["obs_adversary" + suffix] = np.array(obs[..., :n].tolist(), np.float64)
        out["obs_good" + suffix] = np.array(obs[..., n:].tolist(), np.float64)
    return out


@pytest.mark.parametrize("env", [PhysicalDeception(1, 4, "mpe2"), PredatorPrey(2, 3, "mpe2", n_obstacles=1)],
                         ids=lambda e: e.name)
def test_tasks_match_installed_mpe2(env, x64):
    """Physical Deception (``simple_adversary_v3``) and Predator-Prey (``simple_tag_v4``, its 1.1
    ``simple_tag_v3``) at counts the fixtures do not have: positions, velocities, rewards and
    observations within 1e-9 at every step, from random states with contacts, catches, clamped
    speeds and the prey's boundary penalty."""
    rec = _record_mpe2(env, np.random.default_rng(20190514), 20)
    check_replay(env, rec, "float64", env.name)
    if isinstance(env, PredatorPrey):  # what the episodes exercised
        n, pos, vel = env.n_adversaries, rec["agent_pos"], rec["agent_vel"]
        size = np.asarray(env.agent_size)
        gap = np.linalg.norm(pos[..., :, None, :] - pos[..., None, :, :], axis=-1) - (size[:, None] + size[None])
        assert (gap[..., ~np.eye(env.n_agents, dtype=bool)] < 0).any()  # agent contacts
        to_obstacle = np.linalg.norm(pos[..., None, :] - rec["landmark_pos"][:, None, None], axis=-1)
        assert (to_obstacle < (size + 0.2)[:, None]).any()  # obstacle contacts
        assert rec["rewards"][..., :n].max() >= 20  # two caught pairs at once, credited to every adversary
        speed = np.linalg.norm(vel, axis=-1)
        assert np.isclose(speed, np.asarray(env.max_speed), rtol=0, atol=1e-12).any()
        prey = np.abs(pos[..., n:, :])
        assert ((prey >= 0.9) & (prey < 1)).any() and (prey >= 1).any()


def _closed_loop():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "studies" / "mpe2_closed_loop.py"
    spec = importlib.util.spec_from_file_location("mpe2_closed_loop", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("task", [dict(task="physical-deception", good=2),
                                  dict(task="predator-prey", adversaries=2, good=1, obstacles=1)],
                         ids=["physical-deception", "predator-prey"])
def test_a_policy_earns_the_same_returns_inside_mpe2(task):
    """A fixed policy (untrained actors with their weights tripled, so that actions follow the
    observations closely) acting in closed loop in the real mpe2 package and in riskmarl, each
    from its own start states and noise: every agent's mean return agrees within the 95% CI of
    the difference (studies/mpe2_closed_loop.py runs the same for a trained run)."""
    from riskmarl.algos import Config, Trainer

    cl = _closed_loop()
    trainer = Trainer(Config(dynamics="mpe2", **task))
    actors = tuple({**a, "layers": jax.tree_util.tree_map(lambda w: 3.0 * w, a["layers"])} for a in trainer.init(0).actors)
    ours, theirs = cl.riskmarl_returns(trainer, actors, 100), cl.mpe2_returns(trainer, actors, 100)
    assert np.abs(ours.mean(0)).min() > 1.0  # the policy earns something to compare
    assert all(row["agree"] for row in cl.compare(ours, theirs)), cl.compare(ours, theirs)
