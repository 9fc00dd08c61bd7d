"""MPE Physical Deception (``simple_adversary``) in pure JAX: 1 adversary against M good agents,
with M landmarks of which one is the goal.

The good agents know the goal and are rewarded when one of them is near it and the
adversary is far from it; the adversary is rewarded for being near the goal but does not
see which landmark it is, so the good agents gain by covering every landmark. Nothing
collides. It reproduces the recorded trajectories of openai's scenario
(``dynamics="classic"``) and of mpe2's ``simple_adversary_v3`` (``dynamics="mpe2"``) step by
step (docs/environment.md, "Physical Deception"). Same API as
:class:`~riskmarl.envs.keepaway.KeepAway`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from riskmarl import prng
from riskmarl.envs import physics
from riskmarl.envs.physics import SENSITIVITY
from riskmarl.envs.task import EnvState, GoalTask
from riskmarl.errors import ConfigError

AGENT_SIZE = 0.15
LANDMARK_SIZE = 0.08

ADVERSARY_COLOR = np.array([0.85, 0.35, 0.35])
GOOD_COLOR = np.array([0.35, 0.35, 0.85])
LANDMARK_COLOR = np.array([0.15, 0.15, 0.15])
GOAL_COLOR = np.array([0.15, 0.65, 0.15])


@dataclasses.dataclass(frozen=True)
class PhysicalDeception(GoalTask):
    """Physical Deception with 1 adversary, ``n_good`` good agents and as many landmarks (mpe2's
    ``N``); the other arguments as for :class:`~riskmarl.envs.task.ParticleTask`.
    ``n_adversaries`` must be 1: the scenario has exactly one."""

    n_adversaries: int = 1
    n_good: int = 2

    name = "physical-deception"
    title = "Physical Deception"
    sizes = (AGENT_SIZE, AGENT_SIZE, LANDMARK_SIZE)
    accels = (SENSITIVITY, SENSITIVITY)

    def __post_init__(self):
        super().__post_init__()
        if self.n_adversaries != 1:
            raise ConfigError(f"physical-deception has exactly 1 adversary (against N good agents and N landmarks), "
                              f"got {self.n_adversaries} adversaries")

    # ---------------------------------------------------------------- sizes
    @property
    def n_landmarks(self) -> int:
        return self.n_good

    @property
    def obs_dim_adversary(self) -> int:
        return 2 * self.n_landmarks + 2 * (self.n_agents - 1)

    @property
    def obs_dim_good(self) -> int:
        return 2 + self.obs_dim_adversary

    # ---------------------------------------------------------------- state
    def draw_goal(self, key: jax.Array, dtype) -> jax.Array:
        """The goal ~ U{0..L-1}, as ``reset_world`` (``reset_state``: positions ~ U(-1,1)^2,
        velocities 0)."""
        del dtype  # an integer draw
        return prng.randint(key, (), self.n_landmarks).astype(jnp.int32)

    # ---------------------------------------------------------------- readout
    def rewards(self, state: EnvState) -> jax.Array:
        """Rewards of the state, shape (A,), with d_i = |p_i - goal| (``simple_adversary.py``):
        every good agent d_adv - min_j d_j (j over good agents); the adversary -d_adv^2 in
        classic (openai's ``-np.sum(np.square(...))``), -d_adv in mpe2."""
        rel = state.landmark_pos[state.goal] - state.agent_pos
        d_goal = physics.distance(rel)
        good = d_goal[0] - jnp.min(d_goal[1:])
        adversary = -(rel[0, 0] ** 2 + rel[0, 1] ** 2) if self.dynamics == "classic" else -d_goal[0]
        return jnp.concatenate([adversary[None], jnp.broadcast_to(good, (self.n_good,))])

    def palette(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]:
        """(agent colours (A, 3), landmark colours (L, 3), the goal's green) of an unbatched state."""
        agents = np.array([ADVERSARY_COLOR] + [GOOD_COLOR] * self.n_good)
        landmarks = np.array([LANDMARK_COLOR] * self.n_landmarks)
        landmarks[int(state.goal)] = GOAL_COLOR
        return agents, landmarks

    def observations(self, state: EnvState) -> tuple[jax.Array, ...]:
        """Every agent's observation, world order: the adversary [landmarks - self, others - self];
        a good agent [goal - self, landmarks - self, others - self] (docs/environment.md)."""
        pos = state.agent_pos
        landmark_rel = physics.landmarks_relative(state.landmark_pos, pos)
        goal_rel = state.landmark_pos[state.goal][None, :] - pos
        out = [jnp.concatenate([landmark_rel[0], physics.others_relative(pos, 0)])]
        for i in range(1, self.n_agents):
            out.append(jnp.concatenate([goal_rel[i], landmark_rel[i], physics.others_relative(pos, i)]))
        return tuple(out)
