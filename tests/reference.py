"""Replaying the recorded reference trajectories (tests/data/<task>/): with a JAX environment, and
with the formulas of each folder's README ("Dynamics", "Rewards") written out in numpy.

In float64 the numpy copy reproduces the recordings exactly; in float32 it shows how far
float32 arithmetic itself drifts on each trajectory (the contact force is stiff), which sets
the float32 bounds of the JAX replay (``float32_tolerances``).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import envs

FLOAT32_ROUNDING = 1e-6  # a few float32 roundings of the O(1) quantities (and of mpe2's float32 observations)
# Predator-Prey's float32 bound from tests/data/predator_prey/README.md: contacts with the obstacles
# amplify rounding, so XLA's float32 (which rounds differently from numpy's) drifts up to 3.1x as far
# as the numpy copy (mpe2_continuous_N2_M2_L2: 7.1e-6 against 2.3e-6), and other seeds' files further.
FLOAT32_FLOOR = {"predator-prey": 1e-3}
QUANTITIES = ["agent_pos", "agent_vel", "rewards", "obs_adversary", "obs_good", "obs_adversary_reset", "obs_good_reset"]


def task_of(data) -> str:
    """The recording's task (the Keep-Away files predate the field)."""
    return str(data["task"]).replace("_", "-") if "task" in data else "keepaway"


def env_for(data):
    """The environment of the recording's task, counts, dynamics and action form."""
    task = task_of(data)
    obstacles = int(data["n_landmarks"]) if task == "predator-prey" else None
    form = "discrete" if str(data["mode"]) == "discrete" else "vector"
    return envs.make(task, int(data["n_adversaries"]), int(data["n_good"]), str(data["variant"]), obstacles, form)


def start_state(env, data, e: int = slice(None)):
    """The recorded start state(s) of episode(s) ``e`` as ``env``'s state."""
    goal = (data["goal"][e],) if "goal" in data else ()
    return env.make_state(data["agent_pos0"][e], data["landmark_pos"][e], *goal, data["agent_vel0"][e])


# float64 replays compile at XLA's backend optimisation level 0: 45% less compile time, and float64
# rounding differences (~1e-16) far below the 1e-9 checked; float32 replays compile as training does.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


@functools.lru_cache(maxsize=None)
def _replay_program(env, x64: bool):
    """Every episode of a recording, jitted once per environment and precision (the compile is most
    of a replay's cost)."""
    n = env.n_adversaries

    def episode(state, actions):
        obs0 = env.observations(state)

        def body(s, a):
            s = env.physics_step(s, a)
            o = env.observations(s)
            return s, (s.agent_pos, s.agent_vel, env.rewards(s), jnp.stack(o[:n]), jnp.stack(o[n:]))

        traj = jax.lax.scan(body, state, actions)[1]
        return traj + (jnp.stack(obs0[:n]), jnp.stack(obs0[n:]))

    return jax.jit(jax.vmap(episode), compiler_options=FAST_COMPILE if x64 else None)


def replay(env, data) -> dict[str, np.ndarray]:
    """Free-running replay of every episode from the recorded start state and actions."""
    out = _replay_program(env, jax.config.jax_enable_x64)(start_state(env, data), data["actions"])
    return dict(zip(QUANTITIES, (np.asarray(o) for o in out)))


def as_one_hot(env, data):
    """An mpe2 discrete recording as its continuous equivalent: action k as the float32 one-hot
    vector at k, whose u = (a2 - a1, a4 - a3) is exactly the discrete table's. The replay then
    shares the compiled program of the same counts' continuous recording."""
    assert env.dynamics == "mpe2" and env.action_form == "discrete"
    vector = dataclasses.replace(env, action_form="vector")
    return vector, {**dict(data), "actions": np.eye(5, dtype=np.float32)[data["actions"]]}


def _entities(data):
    """(agent sizes, accelerations, speed limits (inf: none), whether agents collide, sizes of the
    landmarks that collide) from the file (Keep-Away's: its README's constants)."""
    if "agent_size" not in data:
        a = len(data["agent_names"])
        return np.full(a, float(data["size"])), np.full(a, float(data["sensitivity"])), np.full(a, np.inf), True, []
    obstacles = [s for s, c in zip(data["landmark_size"], data["landmark_collide"]) if c]
    assert len(obstacles) in (0, len(data["landmark_size"]))  # all landmarks collide, or none
    return (data["agent_size"], data["agent_accel"], data["agent_max_speed"], bool(data["agent_collide"].all()),
            obstacles)


def _rewards(data, pos, landmarks, f):
    """Every agent's reward (E, A) on positions ``pos`` (E, A, 2), per the task's README."""
    task, n = task_of(data), int(data["n_adversaries"])
    if task == "predator-prey":
        caught = np.sqrt(((pos[:, :n, None] - pos[:, None, n:]) ** 2).sum(-1)) < f(0.125)  # (E, N, M)
        x = np.abs(pos[:, n:])
        outside = np.minimum(np.exp(f(2) * x - f(2)), f(10))
        bound = np.where(x < f(0.9), f(0), np.where(x < f(1), (x - f(0.9)) * f(10), outside))
        good = f(-10) * caught.sum(1) - bound[..., 0] - bound[..., 1]
        return np.concatenate([np.repeat(f(10) * caught.sum((1, 2))[:, None], n, 1), good], -1)
    goal = landmarks[np.arange(len(pos)), data["goal"]]
    d_goal = np.sqrt(((goal[:, None] - pos) ** 2).sum(-1))
    if task == "keepaway":
        return np.concatenate([d_goal[:, n:].min(-1, keepdims=True) - d_goal[:, :n], -d_goal[:, n:]], -1)
    adversary = -d_goal[:, :1] ** 2 if str(data["variant"]) == "classic" else -d_goal[:, :1]
    good = d_goal[:, :1] - d_goal[:, 1:].min(-1, keepdims=True)
    return np.concatenate([adversary, np.repeat(good, int(data["n_good"]), 1)], -1)


def _push(delta, dist_min, f):
    dist = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2)
    pen = f(1e-3) * np.logaddexp(f(0.0), -(dist - dist_min) / f(1e-3))
    return f(100.0) * delta / dist[:, None] * pen[:, None]


def numpy_replay(data, dtype) -> dict[str, np.ndarray]:
    """Positions, velocities and rewards of every episode by the README's formulas in numpy at ``dtype``."""
    f = lambda x: np.asarray(x, dtype)  # noqa: E731
    variant, mode = str(data["variant"]), str(data["mode"])
    size, accel, max_speed, collide, obstacles = _entities(data)
    pos, vel, landmarks = f(data["agent_pos0"]), f(data["agent_vel0"]), f(data["landmark_pos"])
    discrete = f([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])
    out = {"agent_pos": [], "agent_vel": [], "rewards": []}
    for a in np.moveaxis(data["actions"], 1, 0):
        if mode == "discrete":
            u = discrete[a]
        elif variant == "classic":
            a = f(a)
            u = np.stack([a[..., 1] - a[..., 2], a[..., 3] - a[..., 4]], -1)
        else:  # the differences in the action's float32, as mpe2 takes them
            u = np.stack([a[..., 2] - a[..., 1], a[..., 4] - a[..., 3]], -1).astype(dtype)
        force = f(accel)[:, None] * u
        for i in range(pos.shape[1]):
            for j in range(i + 1, pos.shape[1] if collide else 0):
                push = _push(pos[:, i] - pos[:, j], f(size[i] + size[j]), f)
                force[:, i] += push
                force[:, j] -= push
            for k, s in enumerate(obstacles):
                force[:, i] += _push(pos[:, i] - landmarks[:, k], f(size[i] + s), f)

        def new_velocity(vel):
            vel = vel * f(0.75) + force * f(0.1)
            speed = np.sqrt(vel[..., 0] ** 2 + vel[..., 1] ** 2)[..., None]
            with np.errstate(invalid="ignore", divide="ignore"):  # the unselected branch at speed 0 or no limit
                return np.where(speed > f(max_speed)[:, None], vel / speed * f(max_speed)[:, None], vel)

        if variant == "classic":
            vel = new_velocity(vel)
            pos = pos + vel * f(0.1)
        else:
            pos = pos + vel * f(0.1)
            vel = new_velocity(vel)
        out["agent_pos"].append(pos)
        out["agent_vel"].append(vel)
        out["rewards"].append(_rewards(data, pos, landmarks, f))
    return {k: np.stack(v, 1) for k, v in out.items()}


def float32_tolerances(data) -> dict[str, float]:
    """Per quantity: twice the drift of the reference formulas themselves in float32 on this
    file, plus a few roundings (at least the task's ``FLOAT32_FLOOR``). Observations are
    differences of positions and velocities."""
    reference = numpy_replay(data, np.float32)
    drift = {k: float(np.max(np.abs(v - data[k]))) for k, v in reference.items()}
    drift["obs_adversary"] = drift["obs_good"] = max(drift["agent_pos"], drift["agent_vel"])
    drift["obs_adversary_reset"] = drift["obs_good_reset"] = 0.0
    floor = FLOAT32_FLOOR.get(task_of(data), 0.0)
    return {k: max(2.0 * v + FLOAT32_ROUNDING, floor) for k, v in drift.items()}


def float64_tolerance(recorded: np.ndarray) -> float:
    # mpe2's observations as its API returns them are float32 casts of its float64 state
    return 1e-5 if recorded.dtype == np.float32 else 1e-9


def check_replay(env, data, precision: str, label: str) -> dict[str, float]:
    """Replay ``data`` with ``env`` and assert every quantity within its bound; returns the errors."""
    got = replay(env, data)
    float32_tol = float32_tolerances(data) if precision == "float32" else None
    errors = {}
    for name, value in got.items():
        want = data[name]
        assert value.shape == want.shape, name
        assert value.dtype == (np.float64 if precision == "float64" else np.float32), name
        errors[name] = err = float(np.max(np.abs(value - want)))
        tol = float64_tolerance(want) if float32_tol is None else float32_tol[name]
        assert err <= tol, f"{label} {name}: max error {err:.2e} > {tol:.1e}"
    return errors
