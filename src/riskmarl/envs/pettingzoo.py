"""PettingZoo ``ParallelEnv`` front end of the JAX MPE tasks (Keep-Away, Physical Deception,
Predator-Prey).

For use with tools that expect the PettingZoo API (one episode at a time, numpy
in and out, agent names as dict keys); training uses the environments directly.
Seeding follows gymnasium / mpe2: ``reset(seed=s)`` restarts the random stream,
``reset()`` continues it (an environment never seeded starts from fresh entropy)::

    env = ParticleParallelEnv(PredatorPrey(3, 1, "mpe2", "discrete"))
    env = KeepAwayParallelEnv(2, 1)  # Keep-Away by its counts
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from riskmarl.envs.base import float_dtype
from riskmarl.envs.keepaway import KeepAway
from riskmarl.envs.physics import ACTION_DIM
from riskmarl.envs.task import ParticleTask


class ParticleParallelEnv(ParallelEnv):
    """One of the MPE tasks (``riskmarl.envs.TASKS``) as a PettingZoo ``ParallelEnv``.

    Args:
        env: the environment, e.g. ``PhysicalDeception(1, 3, "mpe2", "discrete")``; its
            ``max_steps`` are the steps until every agent is truncated (no termination ever).
            Actions per agent: ``classic`` ``vector`` a 5-vector (soft one-hot, any
            floats); ``mpe2`` ``vector`` a 5-vector clipped to [0,1] and taken as
            float32, as mpe2's clip wrapper and Box space do; ``mpe2``
            ``discrete`` an integer 0..4.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "name": "mpe_v0", "is_parallelizable": True, "render_fps": 10}

    def __init__(self, env: ParticleTask, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.metadata = {**self.metadata, "name": f"{env.name}_v0"}
        self.env = env
        self.max_cycles = env.max_steps  # read at every step: pettingzoo's api test overwrites it
        self.render_mode = render_mode
        self.possible_agents = list(self.env.agent_names)
        self.agents: list[str] = []
        # fixed objects, so that seeding a space sticks (pettingzoo's tests check identity)
        self.observation_spaces = {a: self.env.observation_space(i) for i, a in enumerate(self.possible_agents)}
        self.action_spaces = {a: self.env.action_space(i) for i, a in enumerate(self.possible_agents)}
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(sum(self.env.obs_dims),), dtype=np.float32)

        self._reset_fn, self._step_fn = _compiled(self.env)
        self._key = None
        self._state = None
        self._obs: tuple[np.ndarray, ...] = ()
        self._rewards: np.ndarray | None = None
        self._steps = 0

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        del options  # the tasks have no reset options
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        elif self._key is None:
            self._key = jax.random.PRNGKey(np.random.SeedSequence().generate_state(1)[0])
        self._key, key = jax.random.split(self._key)
        self._state, obs, _ = self._reset_fn(key)
        self._set_obs(obs)
        self._rewards = None
        self._steps = 0
        self.agents = self.possible_agents[:]
        return self._obs_dict(), {a: {} for a in self.agents}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over (or never started): call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"no action for {missing}; every live agent must act each step")
        self._state, obs, rewards = self._step_fn(self._state, self._actions_array(actions))
        self._set_obs(obs)
        self._rewards = np.asarray(rewards, np.float64)
        self._steps += 1
        agents = self.agents
        done = self._steps >= self.max_cycles
        out = (
            self._obs_dict(),
            {a: float(r) for a, r in zip(agents, self._rewards)},
            {a: False for a in agents},
            {a: done for a in agents},
            {a: {} for a in agents},
        )
        if done:
            self.agents = []
        return out

    def _actions_array(self, actions: dict) -> np.ndarray:
        acts = [np.asarray(actions[a]) for a in self.possible_agents]
        if self.env.action_form == "discrete":
            for a, k in zip(self.possible_agents, acts):
                if k.shape != () or not np.issubdtype(k.dtype, np.integer) or not 0 <= k < ACTION_DIM:
                    raise ValueError(f"action of {a} must be an integer 0..{ACTION_DIM - 1}, got {k!r}")
            return np.stack(acts).astype(np.int32)
        for a, v in zip(self.possible_agents, acts):
            if v.shape != (ACTION_DIM,):
                raise ValueError(f"action of {a} must be a {ACTION_DIM}-vector, got shape {v.shape}")
        out = np.stack(acts)
        if self.env.dynamics == "mpe2":
            return np.clip(out, 0.0, 1.0).astype(np.float32)
        return out.astype(float_dtype())

    def _set_obs(self, obs) -> None:
        self._obs = tuple(np.asarray(o, np.float32) for o in obs)

    def _obs_dict(self) -> dict[str, np.ndarray]:
        return dict(zip(self.possible_agents, self._obs))

    def state(self) -> np.ndarray:
        """All agents' observations concatenated in world order (as mpe2's ``state()``)."""
        if self._state is None:
            raise RuntimeError("call reset() first")
        return np.concatenate(self._obs)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._state is None:
            raise RuntimeError("call reset() first")
        from riskmarl.envs.render import render_frame  # matplotlib is only needed here

        return render_frame(self.env, self._state, step=self._steps, rewards=self._rewards)

    def close(self) -> None:
        pass


class KeepAwayParallelEnv(ParticleParallelEnv):
    """Keep-Away (MPE ``simple_push``) with N adversaries and M good agents: ``n_adversaries``,
    ``n_good``, ``dynamics``, ``action_form`` as for :class:`KeepAway`, ``max_cycles`` its
    ``max_steps``."""

    def __init__(self, n_adversaries: int = 1, n_good: int = 1, dynamics: str = "classic",
                 action_form: str = "vector", max_cycles: int = 25, render_mode: str | None = None):
        super().__init__(KeepAway(n_adversaries, n_good, dynamics, action_form, max_cycles), render_mode)


@functools.lru_cache(maxsize=None)
def _compiled(env: ParticleTask):
    """Jitted reset and step, shared by all instances with the same configuration."""

    def readout(state):
        return state, env.observations(state), env.rewards(state)

    return jax.jit(lambda key: readout(env.reset_state(key))), jax.jit(lambda s, a: readout(env.physics_step(s, a)))
