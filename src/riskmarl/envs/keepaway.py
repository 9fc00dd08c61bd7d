"""MPE Keep-Away (``simple_push``) in pure JAX, for N adversaries and M good agents.

Exactly the environment of the MADDPG literature (docs/environment.md): it reproduces
the recorded trajectories of the real openai MPE code (``dynamics="classic"``) and of
the maintained Farama ``mpe2`` package (``dynamics="mpe2"``) step by step.

The API is functional, in the style of gymnax / JaxMARL::

    env = KeepAway(n_adversaries=1, n_good=1)
    obs, state = env.reset(key)
    obs, state, rewards, done, info = env.step(key, state, actions)

``obs`` is a tuple with one observation per agent in world order (the N adversaries
first, then the M good agents); ``rewards`` has shape (N+M,). Every function is pure,
jit- and vmap-able, float32 by default and float64 when ``jax_enable_x64`` is on.
For studying single transitions, :meth:`KeepAway.make_state` builds a state from plain
arrays and :meth:`KeepAway.physics_step` advances it one step without any reset.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import prng
from riskmarl.envs.base import float_dtype
from riskmarl.errors import ConfigError

DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0
CONTACT_MARGIN = 1e-3
ENTITY_SIZE = 0.05
MASS = 1.0
SENSITIVITY = 5.0
MAX_STEPS = 25
ACTION_DIM = 5

LANDMARK_COLORS = np.array([[0.1, 0.1 + 0.8, 0.1], [0.1, 0.1, 0.1 + 0.8]])
GOOD_BASE_COLOR = np.array([0.25, 0.25, 0.25])
ADVERSARY_COLOR = np.array([0.75, 0.25, 0.25])

DYNAMICS = ("classic", "mpe2")
ACTION_FORMS = {"classic": ("vector",), "mpe2": ("vector", "discrete")}

# mpe2's discrete actions: [noop, -x, +x, -y, +y]
_MPE2_DISCRETE_U = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.float64)

Dynamics = Literal["classic", "mpe2"]
ActionForm = Literal["vector", "discrete"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvState:
    """The whole physical state of one Keep-Away episode (a pytree).

    Landmarks never move, so this is all the replay buffer needs to store to
    recompute every agent's observation.
    """

    agent_pos: jax.Array  # (A, 2) adversaries first
    agent_vel: jax.Array  # (A, 2)
    landmark_pos: jax.Array  # (2, 2)
    goal: jax.Array  # () int32, index of the goal landmark shared by good agents
    t: jax.Array  # () int32, steps taken in this episode


def _check_count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class KeepAway:
    """Keep-Away with ``n_adversaries`` adversaries and ``n_good`` good agents.

    Args:
        n_adversaries: N >= 1 adversaries (world indices 0..N-1).
        n_good: M >= 1 good agents (world indices N..N+M-1).
        dynamics: ``"classic"`` (openai MPE, velocity first, the paper's 2019 code) or
            ``"mpe2"`` (Farama mpe2 >= 1.0, position first).
        action_form: ``"vector"`` (a 5-vector per agent; classic reads it as a soft
            one-hot, u = (a1-a2, a3-a4); mpe2 as its continuous action in [0,1]^5,
            u = (a2-a1, a4-a3)) or ``"discrete"`` (mpe2 only: integer 0..4 =
            noop, -x, +x, -y, +y).
        max_steps: episode length (25 in the literature); episodes are truncated,
            never terminated.
    """

    n_adversaries: int = 1
    n_good: int = 1
    dynamics: Dynamics = "classic"
    action_form: ActionForm = "vector"
    max_steps: int = MAX_STEPS

    deterministic = True  # the next state is a function of the state and the joint action

    def __post_init__(self):
        _check_count("n_adversaries", self.n_adversaries)
        _check_count("n_good", self.n_good)
        _check_count("max_steps", self.max_steps)
        if self.dynamics not in DYNAMICS:
            raise ConfigError(f"unknown dynamics {self.dynamics!r}; allowed: {', '.join(DYNAMICS)}")
        allowed = ACTION_FORMS[self.dynamics]
        if self.action_form not in allowed:
            raise ConfigError(
                f"action_form {self.action_form!r} is not available for dynamics "
                f"{self.dynamics!r}; allowed: {', '.join(allowed)}"
            )

    # ---------------------------------------------------------------- sizes
    @property
    def n_agents(self) -> int:
        return self.n_adversaries + self.n_good

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    @property
    def obs_dim_adversary(self) -> int:
        return 6 + 2 * (self.n_agents - 1)

    @property
    def obs_dim_good(self) -> int:
        return 17 + 2 * (self.n_agents - 1)

    @property
    def obs_dims(self) -> tuple[int, ...]:
        """Observation size of every agent, in world order."""
        return (self.obs_dim_adversary,) * self.n_adversaries + (self.obs_dim_good,) * self.n_good

    @property
    def agent_names(self) -> tuple[str, ...]:
        """mpe2's names: ``adversary_0``.., then ``agent_0``.."""
        return tuple(f"adversary_{i}" for i in range(self.n_adversaries)) + tuple(
            f"agent_{j}" for j in range(self.n_good)
        )

    @property
    def action_shape(self) -> tuple[int, ...]:
        """Shape of the ``actions`` argument of :meth:`step`."""
        if self.action_form == "discrete":
            return (self.n_agents,)
        return (self.n_agents, ACTION_DIM)

    def observation_space(self, agent: int):
        """gymnasium Box of agent ``agent`` (world index)."""
        from gymnasium import spaces

        return spaces.Box(-np.inf, np.inf, shape=(self.obs_dims[agent],), dtype=np.float32)

    def action_space(self, agent: int):
        """gymnasium space of one agent's action."""
        from gymnasium import spaces

        del agent  # every agent has the same action space
        if self.action_form == "discrete":
            return spaces.Discrete(ACTION_DIM)
        return spaces.Box(0.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)

    # ---------------------------------------------------------------- state
    def make_state(self, agent_pos, landmark_pos, goal, agent_vel=None, t=0) -> EnvState:
        """Build a state from plain arrays (positions (A,2), landmarks (2,2), goal in {0,1})."""
        dtype = float_dtype()
        agent_pos = jnp.asarray(agent_pos, dtype)
        if agent_pos.shape[-2:] != (self.n_agents, 2):
            raise ValueError(f"agent_pos must have shape (..., {self.n_agents}, 2), got {agent_pos.shape}")
        agent_vel = jnp.zeros_like(agent_pos) if agent_vel is None else jnp.asarray(agent_vel, dtype)
        if agent_vel.shape != agent_pos.shape:
            raise ValueError(f"agent_vel must have shape {agent_pos.shape}, got {agent_vel.shape}")
        landmark_pos = jnp.asarray(landmark_pos, dtype)
        if landmark_pos.shape[-2:] != (2, 2):
            raise ValueError(f"landmark_pos must have shape (..., 2, 2), got {landmark_pos.shape}")
        goal = jnp.asarray(goal, jnp.int32)
        t = jnp.broadcast_to(jnp.asarray(t, jnp.int32), goal.shape)
        return EnvState(agent_pos, agent_vel, landmark_pos, goal, t)

    def reset_state(self, key: jax.Array) -> EnvState:
        """Draw a start state: positions ~ U(-1,1)^2, velocities 0, goal ~ U{0,1}."""
        dtype = float_dtype()
        u = prng.uniform_range(key, (self.n_agents + 2, 2), dtype, -1.0, 1.0)  # jax.random's, as one kernel
        goal = prng.bernoulli(prng.fold_in(key, 1), dtype).astype(jnp.int32)
        return EnvState(
            agent_pos=u[: self.n_agents],
            agent_vel=jnp.zeros((self.n_agents, 2), dtype),
            landmark_pos=u[self.n_agents :],
            goal=goal,
            t=jnp.zeros((), jnp.int32),
        )

    def reset(self, key: jax.Array) -> tuple[tuple[jax.Array, ...], EnvState]:
        state = self.reset_state(key)
        return self.observations(state), state

    # ---------------------------------------------------------------- physics
    def _check_actions(self, actions: jax.Array) -> jax.Array:
        actions = jnp.asarray(actions)
        if actions.shape != self.action_shape:
            what = "integers 0..4, one per agent" if self.action_form == "discrete" else "a 5-vector per agent"
            raise ValueError(
                f"actions must have shape {self.action_shape} ({what}, {self.n_agents} agents, "
                f"dynamics={self.dynamics!r}, action_form={self.action_form!r}), got {actions.shape}"
            )
        if self.action_form == "discrete" and not jnp.issubdtype(actions.dtype, jnp.integer):
            raise ValueError(f"discrete actions must be integers 0..4, got dtype {actions.dtype}")
        return actions

    def action_force(self, actions: jax.Array) -> jax.Array:
        """Decode actions into the control force 5 * u_i, shape (A, 2) (docs/environment.md)."""
        actions = self._check_actions(actions)
        dtype = float_dtype()
        if self.action_form == "discrete":
            u = jnp.asarray(_MPE2_DISCRETE_U, dtype)[actions]
        elif self.dynamics == "classic":
            a = actions.astype(dtype)
            u = jnp.stack([a[:, 1] - a[:, 2], a[:, 3] - a[:, 4]], axis=-1)
        else:  # mpe2 continuous: the differences are taken in the action's dtype
            u = jnp.stack([actions[:, 2] - actions[:, 1], actions[:, 4] - actions[:, 3]], axis=-1)
            u = u.astype(dtype)
        return SENSITIVITY * u

    @staticmethod
    def contact_forces(agent_pos: jax.Array) -> jax.Array:
        """Sum of the soft collision forces on every agent, shape (A, 2).

        For a pair at distance d: 100 * delta/d * k*softplus(-(d - 0.1)/k), k = 1e-3.
        Two agents at exactly the same point (d == 0) have no defined direction: the
        references produce NaN there; here that pair exerts no force.
        """
        n = agent_pos.shape[0]
        k = CONTACT_MARGIN
        force = [jnp.zeros_like(agent_pos[0])] * n
        # one pair at a time, in the reference's order: XLA CPU computes (A, A, 2)
        # tensors with size-2 minor axes and their reductions an order of magnitude slower
        for a in range(n):
            for b in range(a + 1, n):
                delta = agent_pos[a] - agent_pos[b]
                dist2 = delta[0] ** 2 + delta[1] ** 2
                apart = dist2 > 0
                dist = jnp.sqrt(jnp.where(apart, dist2, 1.0))
                pen = k * jnp.logaddexp(0.0, -(dist - 2 * ENTITY_SIZE) / k)
                f = jnp.where(apart, CONTACT_FORCE * delta / dist * pen, 0.0)
                force[a] = force[a] + f
                force[b] = force[b] - f
        return jnp.stack(force)

    def physics_step(self, state: EnvState, actions: jax.Array) -> EnvState:
        """Advance the physics by one step, no reset; ``t`` increases by one."""
        force = self.action_force(actions) + self.contact_forces(state.agent_pos)
        decay = 1.0 - DAMPING
        if self.dynamics == "classic":  # semi-implicit Euler: velocity first
            vel = state.agent_vel * decay + force / MASS * DT
            pos = state.agent_pos + vel * DT
        else:  # explicit Euler: position first
            pos = state.agent_pos + state.agent_vel * DT
            vel = state.agent_vel * decay + force / MASS * DT
        return dataclasses.replace(state, agent_pos=pos, agent_vel=vel, t=state.t + 1)

    # ---------------------------------------------------------------- readout
    def rewards(self, state: EnvState) -> jax.Array:
        """Rewards of the state, shape (A,): good -|p_j - goal|; adversary min_j d_j - |p_i - goal|."""
        goal_pos = jnp.where(state.goal == 0, state.landmark_pos[0], state.landmark_pos[1])
        rel = goal_pos - state.agent_pos
        d_goal = jnp.sqrt(rel[:, 0] ** 2 + rel[:, 1] ** 2)
        n = self.n_adversaries
        good = -d_goal[n:]
        adversary = jnp.min(d_goal[n:]) - d_goal[:n]
        return jnp.concatenate([adversary, good])

    def good_color(self, goal: jax.Array) -> jax.Array:
        """A good agent's colour, (0.25, 0.25, 0.25) + 0.5 at index goal+1."""
        dtype = float_dtype()
        return jnp.asarray(GOOD_BASE_COLOR, dtype) + 0.5 * jax.nn.one_hot(goal + 1, 3, dtype=dtype)

    def observations(self, state: EnvState) -> tuple[jax.Array, ...]:
        """Every agent's observation, world order (docs/environment.md)."""
        dtype = state.agent_pos.dtype
        pos, vel = state.agent_pos, state.agent_vel
        landmark_rel = state.landmark_pos[None, :, :] - pos[:, None, :]  # (A, 2, 2)
        goal_rel = jnp.where(state.goal == 0, state.landmark_pos[0], state.landmark_pos[1])[None, :] - pos
        colors = jnp.asarray(LANDMARK_COLORS, dtype).reshape(-1)
        own_color = self.good_color(state.goal)
        out = []
        for i in range(self.n_agents):
            others = jnp.concatenate([pos[j] - pos[i] for j in range(self.n_agents) if j != i])
            if i < self.n_adversaries:
                out.append(jnp.concatenate([vel[i], landmark_rel[i].reshape(-1), others]))
            else:
                out.append(
                    jnp.concatenate(
                        [vel[i], goal_rel[i], own_color, landmark_rel[i].reshape(-1), colors, others]
                    )
                )
        return tuple(out)

    # ---------------------------------------------------------------- step
    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[tuple[jax.Array, ...], EnvState, jax.Array, jax.Array, dict]:
        """One environment step with auto-reset after ``max_steps``.

        Returns ``(obs, state, rewards, done, info)``. When ``done`` is True the episode
        was truncated: ``obs`` and ``state`` are those of a fresh episode drawn with
        ``key``, and ``info["final_state"]`` / ``info["final_obs"]`` hold the last state
        of the finished one (``rewards`` always belong to the step just taken).
        """
        return self.step_to(self.reset_state(key), state, actions)

    def step_to(
        self, fresh: EnvState, state: EnvState, actions: jax.Array
    ) -> tuple[tuple[jax.Array, ...], EnvState, jax.Array, jax.Array, dict]:
        """``step`` with the next episode's start state given (drawn in advance, e.g. for a
        block of frames at once) instead of drawn from a key."""
        final = self.physics_step(state, actions)
        rewards = self.rewards(final)
        done = final.t >= self.max_steps
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, final)
        info = {"final_state": final, "final_obs": self.observations(final)}
        return self.observations(new_state), new_state, rewards, done, info
