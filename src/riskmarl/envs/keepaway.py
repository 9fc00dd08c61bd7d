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

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import prng
from riskmarl.envs import physics
from riskmarl.envs.base import float_dtype
from riskmarl.envs.physics import SENSITIVITY
from riskmarl.envs.task import EnvState, GoalTask

ENTITY_SIZE = 0.05

LANDMARK_COLORS = np.array([[0.1, 0.1 + 0.8, 0.1], [0.1, 0.1, 0.1 + 0.8]])
GOOD_BASE_COLOR = np.array([0.25, 0.25, 0.25])
ADVERSARY_COLOR = np.array([0.75, 0.25, 0.25])


@dataclasses.dataclass(frozen=True)
class KeepAway(GoalTask):
    """Keep-Away with ``n_adversaries`` adversaries and ``n_good`` good agents (the
    arguments of :class:`~riskmarl.envs.task.ParticleTask`)."""

    name = "keepaway"
    title = "Keep-Away"
    sizes = (ENTITY_SIZE, ENTITY_SIZE, ENTITY_SIZE)
    accels = (SENSITIVITY, SENSITIVITY)

    # ---------------------------------------------------------------- sizes
    @property
    def n_landmarks(self) -> int:
        return 2

    @property
    def obs_dim_adversary(self) -> int:
        return 6 + 2 * (self.n_agents - 1)

    @property
    def obs_dim_good(self) -> int:
        return 17 + 2 * (self.n_agents - 1)

    # ---------------------------------------------------------------- state
    @staticmethod
    def draw_goal(key: jax.Array, dtype) -> jax.Array:
        """The goal ~ U{0,1} (``reset_state``: positions ~ U(-1,1)^2, velocities 0)."""
        return prng.bernoulli(key, dtype).astype(jnp.int32)

    # ---------------------------------------------------------------- physics
    def contact_forces(self, agent_pos: jax.Array) -> jax.Array:
        """Sum of the soft collision forces on every agent, shape (A, 2): every pair of agents
        collides (``physics.contact_forces``); landmarks do not."""
        return physics.contact_forces(agent_pos, self.agent_size)

    def total_force(self, state: EnvState, actions: jax.Array) -> jax.Array:
        return self.action_force(actions) + self.contact_forces(state.agent_pos)

    # ---------------------------------------------------------------- readout
    def rewards(self, state: EnvState) -> jax.Array:
        """Rewards of the state, shape (A,): good -|p_j - goal|; adversary min_j d_j - |p_i - goal|."""
        goal_pos = jnp.where(state.goal == 0, state.landmark_pos[0], state.landmark_pos[1])
        d_goal = physics.distance(goal_pos - state.agent_pos)
        n = self.n_adversaries
        good = -d_goal[n:]
        adversary = jnp.min(d_goal[n:]) - d_goal[:n]
        return jnp.concatenate([adversary, good])

    def good_color(self, goal: jax.Array) -> jax.Array:
        """A good agent's colour, (0.25, 0.25, 0.25) + 0.5 at index goal+1."""
        dtype = float_dtype()
        return jnp.asarray(GOOD_BASE_COLOR, dtype) + 0.5 * jax.nn.one_hot(goal + 1, 3, dtype=dtype)

    def palette(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]:
        """(agent colours (A, 3), landmark colours (2, 3)) of an unbatched state, for pictures."""
        good = np.asarray(self.good_color(state.goal), np.float64)
        agents = np.array([ADVERSARY_COLOR] * self.n_adversaries + [good] * self.n_good)
        return agents, LANDMARK_COLORS

    def observations(self, state: EnvState) -> tuple[jax.Array, ...]:
        """Every agent's observation, world order (docs/environment.md)."""
        dtype = state.agent_pos.dtype
        pos, vel = state.agent_pos, state.agent_vel
        landmark_rel = physics.landmarks_relative(state.landmark_pos, pos)
        goal_rel = jnp.where(state.goal == 0, state.landmark_pos[0], state.landmark_pos[1])[None, :] - pos
        colors = jnp.asarray(LANDMARK_COLORS, dtype).reshape(-1)
        own_color = self.good_color(state.goal)
        out = []
        for i in range(self.n_agents):
            others = physics.others_relative(pos, i)
            if i < self.n_adversaries:
                out.append(jnp.concatenate([vel[i], landmark_rel[i], others]))
            else:
                out.append(
                    jnp.concatenate(
                        [vel[i], goal_rel[i], own_color, landmark_rel[i], colors, others]
                    )
                )
        return tuple(out)
