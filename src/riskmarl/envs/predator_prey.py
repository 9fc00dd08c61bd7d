"""MPE Predator-Prey (``simple_tag``) in pure JAX: N adversaries (predators) chase M good agents
(prey, smaller and faster) among L fixed obstacles.

Every adversary earns +10 for every (adversary, prey) pair in contact; a prey loses 10 per
adversary touching it and pays a penalty for leaving the [-0.9, 0.9]^2 box. Agents collide
with each other and with the obstacles; both kinds of agents have a speed limit. It
reproduces the recorded trajectories of openai's scenario (``dynamics="classic"``) and of
mpe2's ``simple_tag_v4`` (its 1.1 ``simple_tag_v3``, ``dynamics="mpe2"``) step by step
(docs/environment.md, "Predator-Prey"). Same API as :class:`~riskmarl.envs.keepaway.KeepAway`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import prng
from riskmarl.envs import physics
from riskmarl.envs.base import float_dtype
from riskmarl.envs.task import ParticleTask, check_count

ADVERSARY_SIZE, GOOD_SIZE, OBSTACLE_SIZE = 0.075, 0.05, 0.2
ADVERSARY_ACCEL, GOOD_ACCEL = 3.0, 4.0
ADVERSARY_MAX_SPEED, GOOD_MAX_SPEED = 1.0, 1.3
CATCH_REWARD = 10.0
OBSTACLE_BOX = 0.9  # obstacles start in [-0.9, 0.9]^2

ADVERSARY_COLOR = np.array([0.85, 0.35, 0.35])
GOOD_COLOR = np.array([0.35, 0.85, 0.35])
OBSTACLE_COLOR = np.array([0.25, 0.25, 0.25])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PredatorPreyState:
    """The whole physical state of one Predator-Prey episode (a pytree)."""

    agent_pos: jax.Array  # (A, 2) adversaries first
    agent_vel: jax.Array  # (A, 2)
    landmark_pos: jax.Array  # (L, 2) the obstacles, which never move
    t: jax.Array  # () int32, steps taken in this episode


def boundary_penalty(x: jax.Array) -> jax.Array:
    """A prey's penalty for one coordinate's magnitude x = |p| (``simple_tag.py``'s ``bound``):
    0 below 0.9, 10 (x - 0.9) below 1, then min(exp(2x - 2), 10)."""
    return jnp.where(x < 0.9, 0.0, jnp.where(x < 1.0, (x - 0.9) * 10, jnp.minimum(jnp.exp(2 * x - 2), 10.0)))


@dataclasses.dataclass(frozen=True)
class PredatorPrey(ParticleTask):
    """Predator-Prey with ``n_adversaries`` predators, ``n_good`` prey and ``n_obstacles`` >= 0
    obstacles (mpe2's ``num_adversaries``, ``num_good``, ``num_obstacles``, with its defaults);
    the other arguments as for :class:`~riskmarl.envs.task.ParticleTask`."""

    n_adversaries: int = 3
    n_good: int = 1
    n_obstacles: int = 2

    name = "predator-prey"
    title = "Predator-Prey"
    sizes = (ADVERSARY_SIZE, GOOD_SIZE, OBSTACLE_SIZE)
    accels = (ADVERSARY_ACCEL, GOOD_ACCEL)
    max_speeds = (ADVERSARY_MAX_SPEED, GOOD_MAX_SPEED)

    def __post_init__(self):
        super().__post_init__()
        check_count("n_obstacles", self.n_obstacles, minimum=0)

    # ---------------------------------------------------------------- sizes
    @property
    def n_landmarks(self) -> int:
        return self.n_obstacles

    @property
    def obs_dim_good(self) -> int:
        return 4 + 2 * self.n_obstacles + 2 * (self.n_agents - 1) + 2 * (self.n_good - 1)

    @property
    def obs_dim_adversary(self) -> int:
        return self.obs_dim_good + 2

    # ---------------------------------------------------------------- state
    def make_state(self, agent_pos, landmark_pos, agent_vel=None, t=0) -> PredatorPreyState:
        """Build a state from plain arrays (positions (A,2), obstacles (L,2))."""
        agent_pos, agent_vel, landmark_pos = self.state_arrays(agent_pos, landmark_pos, agent_vel)
        t = jnp.broadcast_to(jnp.asarray(t, jnp.int32), agent_pos.shape[:-2])
        return PredatorPreyState(agent_pos, agent_vel, landmark_pos, t)

    def reset_state(self, key: jax.Array) -> PredatorPreyState:
        """Draw a start state as ``reset_world``: agents ~ U(-1,1)^2, obstacles ~ U(-0.9,0.9)^2
        (0.9 times a U(-1,1)^2 draw, one kernel for both), velocities 0."""
        dtype = float_dtype()
        u = prng.uniform_range(key, (self.n_agents + self.n_obstacles, 2), dtype, -1.0, 1.0)
        return PredatorPreyState(
            agent_pos=u[: self.n_agents],
            agent_vel=jnp.zeros((self.n_agents, 2), dtype),
            landmark_pos=OBSTACLE_BOX * u[self.n_agents :],
            t=jnp.zeros((), jnp.int32),
        )

    # ---------------------------------------------------------------- physics
    def total_force(self, state: PredatorPreyState, actions: jax.Array) -> jax.Array:
        """Control force plus the contacts of every agent pair and every agent with every obstacle."""
        contact = physics.contact_forces(state.agent_pos, self.agent_size, state.landmark_pos, self.landmark_size)
        return self.action_force(actions) + contact

    # ---------------------------------------------------------------- readout
    def caught(self, state: PredatorPreyState) -> jax.Array:
        """(N, M) bool: adversary i touches prey j, |p_i - p_j| < size_i + size_j (``is_collision``)."""
        n = self.n_adversaries
        gap = state.agent_pos[:n, None, :] - state.agent_pos[None, n:, :]
        return physics.distance(gap) < ADVERSARY_SIZE + GOOD_SIZE

    def rewards(self, state: PredatorPreyState) -> jax.Array:
        """Rewards of the state, shape (A,) (``simple_tag.py``, no shaping): every adversary +10 per
        caught (adversary, prey) pair, all pairs counted; prey j -10 per adversary touching it,
        minus the boundary penalty of |x_j| and of |y_j|."""
        caught = self.caught(state).astype(state.agent_pos.dtype)
        prey = jnp.abs(state.agent_pos[self.n_adversaries :])
        good = -CATCH_REWARD * caught.sum(0) - boundary_penalty(prey[:, 0]) - boundary_penalty(prey[:, 1])
        adversary = jnp.broadcast_to(CATCH_REWARD * caught.sum(), (self.n_adversaries,))
        return jnp.concatenate([adversary, good])

    def palette(self, state: PredatorPreyState) -> tuple[np.ndarray, np.ndarray]:
        """(agent colours (A, 3), obstacle colours (L, 3)), for pictures."""
        del state  # the colours never change
        agents = np.array([ADVERSARY_COLOR] * self.n_adversaries + [GOOD_COLOR] * self.n_good)
        return agents, np.array([OBSTACLE_COLOR] * self.n_obstacles).reshape(-1, 3)

    def observations(self, state: PredatorPreyState) -> tuple[jax.Array, ...]:
        """Every agent's observation, world order: [own velocity, own position, obstacles - self,
        others - self, the velocities of the other prey] (docs/environment.md)."""
        pos, vel = state.agent_pos, state.agent_vel
        obstacle_rel = physics.landmarks_relative(state.landmark_pos, pos)
        out = []
        for i in range(self.n_agents):
            prey_vel = [vel[j] for j in range(self.n_adversaries, self.n_agents) if j != i]
            out.append(jnp.concatenate([vel[i], pos[i], obstacle_rel[i], physics.others_relative(pos, i), *prey_vel]))
        return tuple(out)
