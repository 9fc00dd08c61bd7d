"""The environment interface that the trainer, the evaluation and the adapters program against.

An environment is a frozen dataclass of its settings whose methods are pure JAX functions
(jit- and vmap-able), in the style of gymnax and JaxMARL. Its state is a frozen dataclass
pytree. Agents are in world order: the ``n_adversaries`` adversaries first, then the good
agents, with one observation vector each and a ``action_dim``-vector action each. The state
has a field ``t``, the step within the episode (what evaluation and the critics' optional
time input read).

A second task implements these members (``step`` and ``step_to`` by inheriting
``AutoReset``) and registers itself in ``riskmarl.envs.TASKS``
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


class AutoReset:
    """``step`` and ``step_to`` of an environment from its ``physics_step``, ``rewards``,
    ``observations``, ``reset_state`` and ``max_steps``: the auto-resetting step every task shares."""

    def step(self, key: jax.Array, state, actions: jax.Array):
        """One environment step with auto-reset after ``max_steps``.

        Returns ``(obs, state, rewards, done, info)``. When ``done`` is True the episode
        was truncated: ``obs`` and ``state`` are those of a fresh episode drawn with
        ``key``, and ``info["final_state"]`` / ``info["final_obs"]`` hold the last state
        of the finished one (``rewards`` always belong to the step just taken).
        """
        return self.step_to(self.reset_state(key), state, actions)

    def step_to(self, fresh, state, actions: jax.Array):
        """``step`` with the next episode's start state given (drawn in advance, e.g. for a
        block of frames at once) instead of drawn from a key."""
        final = self.physics_step(state, actions)
        done = final.t >= self.max_steps
        new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, final)
        info = {"final_state": final, "final_obs": self.observations(final)}
        return self.observations(new_state), new_state, self.rewards(final), done, info
