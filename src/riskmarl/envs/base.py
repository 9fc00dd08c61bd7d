"""The environment interface that the trainer, the evaluation and the adapters program against.

An environment is a frozen dataclass of its settings whose methods are pure JAX functions
(jit- and vmap-able), in the style of gymnax and JaxMARL. Its state is a frozen dataclass
pytree. Agents are in world order: the ``n_adversaries`` adversaries first, then the good
agents, with one observation vector each and a ``action_dim``-vector action each. The state
has a field ``t``, the step within the episode (what evaluation and the critics' optional
time input read).

A second task implements these members and registers itself in ``riskmarl.envs.TASKS``
(docs/environment.md, "Adding a task"), or is given to the trainer as it is
(``Trainer(config, env)``); ``riskmarl.envs.jaxmarl`` puts JaxMARL's MPE tasks behind them.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp


def float_dtype():
    """The float dtype of states and networks: float64 when JAX's x64 mode is on, else float32."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


class Environment(Protocol):
    n_adversaries: int
    """Agents 0..n_adversaries-1 are adversaries (a team in the reports), the rest good agents."""
    max_steps: int
    """The episode length: episodes are truncated after this many steps, never terminated."""
    deterministic: bool
    """Whether the next state and rewards are a function of the state and the joint action.
    The trainer's replay buffer then stores states and actions alone and recomputes the rest."""

    @property
    def n_agents(self) -> int: ...

    @property
    def obs_dims(self) -> tuple[int, ...]:
        """Observation size of every agent."""

    @property
    def action_dim(self) -> int:
        """Size of every agent's action vector."""

    @property
    def agent_names(self) -> tuple[str, ...]: ...

    def reset_state(self, key: jax.Array) -> Any:
        """A start state drawn with ``key``."""

    def reset(self, key: jax.Array) -> tuple[tuple[jax.Array, ...], Any]:
        """(observations, start state)."""

    def observations(self, state) -> tuple[jax.Array, ...]:
        """Every agent's observation of ``state``."""

    def physics_step(self, state, actions: jax.Array) -> Any:
        """The state after one step of the joint action (..., n_agents, action_dim), no reset."""

    def rewards(self, state) -> jax.Array:
        """Every agent's reward (n_agents,) on arriving in ``state``."""

    def step(self, key: jax.Array, state, actions: jax.Array):
        """(observations, state, rewards, done, info), resetting with ``key`` after ``max_steps``."""

    def step_to(self, fresh, state, actions: jax.Array):
        """``step`` with the next episode's start state ``fresh`` given instead of drawn."""
