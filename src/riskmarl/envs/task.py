"""What every MPE task shares around its physics: settings, sizes, names, spaces, action checks,
reset and the auto-resetting step (the ``base.Environment`` interface).

A task subclasses :class:`ParticleTask` (a frozen dataclass) and supplies its entities
(``n_landmarks`` and the class attributes ``sizes``, ``accels``, ``max_speeds``), its
``reset_state`` (a :class:`GoalTask` only its ``draw_goal``), ``total_force`` where
something collides, ``observations`` (with ``obs_dim_adversary`` and ``obs_dim_good``),
``rewards`` and ``palette`` (colours, for pictures only).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import prng
from riskmarl.envs import physics
from riskmarl.envs.base import AutoReset, float_dtype
from riskmarl.envs.physics import ACTION_DIM, ACTION_FORMS, DYNAMICS, ActionForm, Dynamics
from riskmarl.errors import ConfigError

MAX_STEPS = 25


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvState:
    """The whole physical state of an episode of a task with one goal landmark (a pytree):
    Keep-Away and Physical Deception.

    Landmarks never move, so this is all the replay buffer needs to store to
    recompute every agent's observation.
    """

    agent_pos: jax.Array  # (A, 2) adversaries first
    agent_vel: jax.Array  # (A, 2)
    landmark_pos: jax.Array  # (L, 2)
    goal: jax.Array  # () int32, index of the goal landmark shared by every agent that knows it
    t: jax.Array  # () int32, steps taken in this episode


def check_count(name: str, value: Any, minimum: int = 1) -> int:
    """``value`` as an int, or ConfigError unless it is an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class ParticleTask(AutoReset):
    """An MPE task with ``n_adversaries`` adversaries and ``n_good`` good agents.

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
    # the entities, class attributes of each task (not fields): ``sizes`` = (adversary, good agent,
    # landmark) radii, ``accels`` = (adversary, good agent) control force per unit action,
    # ``max_speeds`` = (adversary, good agent) speed limits or None (no limit)
    max_speeds = None

    def __post_init__(self):
        check_count("n_adversaries", self.n_adversaries)
        check_count("n_good", self.n_good)
        check_count("max_steps", self.max_steps)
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

    def per_agent(self, adversary, good) -> tuple:
        """One value per agent, world order: ``adversary`` for the adversaries, ``good`` for the rest."""
        return (adversary,) * self.n_adversaries + (good,) * self.n_good

    @property
    def agent_size(self) -> tuple[float, ...]:
        return self.per_agent(*self.sizes[:2])

    @property
    def landmark_size(self) -> tuple[float, ...]:
        return (self.sizes[2],) * self.n_landmarks

    @property
    def accel(self):
        """The control force per unit action: one number where every agent has the same (one
        multiply), else (A, 1)."""
        if self.accels[0] == self.accels[1]:
            return self.accels[0]
        return jnp.asarray(self.per_agent(*self.accels), float_dtype())[:, None]

    @property
    def max_speed(self) -> tuple[float, ...] | None:
        """Every agent's speed limit, or None (no limit)."""
        return None if self.max_speeds is None else self.per_agent(*self.max_speeds)

    @property
    def obs_dims(self) -> tuple[int, ...]:
        """Observation size of every agent, in world order."""
        return self.per_agent(self.obs_dim_adversary, self.obs_dim_good)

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
    def state_arrays(self, agent_pos, landmark_pos, agent_vel=None) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(agent_pos, agent_vel, landmark_pos) from plain arrays, checked and in the float dtype,
        for a task's ``make_state`` (velocities default to 0)."""
        dtype = float_dtype()
        agent_pos = jnp.asarray(agent_pos, dtype)
        if agent_pos.shape[-2:] != (self.n_agents, 2):
            raise ValueError(f"agent_pos must have shape (..., {self.n_agents}, 2), got {agent_pos.shape}")
        agent_vel = jnp.zeros_like(agent_pos) if agent_vel is None else jnp.asarray(agent_vel, dtype)
        if agent_vel.shape != agent_pos.shape:
            raise ValueError(f"agent_vel must have shape {agent_pos.shape}, got {agent_vel.shape}")
        landmark_pos = jnp.asarray(landmark_pos, dtype)
        if landmark_pos.shape[-2:] != (self.n_landmarks, 2):
            raise ValueError(f"landmark_pos must have shape (..., {self.n_landmarks}, 2), got {landmark_pos.shape}")
        return agent_pos, agent_vel, landmark_pos

    def reset(self, key: jax.Array) -> tuple[tuple[jax.Array, ...], Any]:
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
        """Decode actions into the control force accel_i * u_i, shape (A, 2) (docs/environment.md)."""
        return self.accel * physics.decode_actions(self._check_actions(actions), self.dynamics, self.action_form)

    def total_force(self, state, actions: jax.Array) -> jax.Array:
        """Every agent's force, (A, 2): the control force alone where nothing collides."""
        return self.action_force(actions)

    def physics_step(self, state, actions: jax.Array):
        """Advance the physics by one step, no reset; ``t`` increases by one."""
        force = self.total_force(state, actions)
        pos, vel = physics.integrate(state.agent_pos, state.agent_vel, force, self.dynamics, self.max_speed)
        return dataclasses.replace(state, agent_pos=pos, agent_vel=vel, t=state.t + 1)

    # ---------------------------------------------------------------- step


@dataclasses.dataclass(frozen=True)
class GoalTask(ParticleTask):
    """A task whose state is an :class:`EnvState`: one goal landmark among its landmarks."""

    def reset_state(self, key: jax.Array) -> EnvState:
        """Draw a start state as ``reset_world``: agent and landmark positions ~ U(-1,1)^2 (one
        draw of (A+L, 2), agents first, jax.random's as one kernel), velocities 0, the goal by
        ``draw_goal`` from ``fold_in(key, 1)``."""
        dtype = float_dtype()
        u = prng.uniform_range(key, (self.n_agents + self.n_landmarks, 2), dtype, -1.0, 1.0)
        return EnvState(
            agent_pos=u[: self.n_agents],
            agent_vel=jnp.zeros((self.n_agents, 2), dtype),
            landmark_pos=u[self.n_agents :],
            goal=self.draw_goal(prng.fold_in(key, 1), dtype),
            t=jnp.zeros((), jnp.int32),
        )

    def make_state(self, agent_pos, landmark_pos, goal, agent_vel=None, t=0) -> EnvState:
        """Build a state from plain arrays (positions (A,2), landmarks (L,2), goal in 0..L-1)."""
        agent_pos, agent_vel, landmark_pos = self.state_arrays(agent_pos, landmark_pos, agent_vel)
        goal = jnp.asarray(goal, jnp.int32)
        t = jnp.broadcast_to(jnp.asarray(t, jnp.int32), goal.shape)
        return EnvState(agent_pos, agent_vel, landmark_pos, goal, t)
