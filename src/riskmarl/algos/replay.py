"""Replay buffer of compact physical states (docs/algorithm.md, "Replay").

In an environment whose transitions are deterministic given the joint action (Keep-Away),
a transition is fully described by the state before the step and the actions: the next state, the rewards and every
agent's observations are recomputed when a batch is sampled. For 1v1 that is 24
numbers per transition instead of ~70, which lets 30 seeds of 1e6 transitions fit.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from riskmarl import prng


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Replay:
    states: object  # the environment's state pytree; every leaf has a leading capacity axis
    actions: jax.Array  # (capacity, A, 5)
    size: jax.Array  # () int32, transitions stored (<= capacity)
    ptr: jax.Array  # () int32, next write position


def replay_init(template_state, action_shape: tuple[int, ...], capacity: int, dtype) -> Replay:
    states = jax.tree_util.tree_map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype), template_state)
    return Replay(states, jnp.zeros((capacity,) + action_shape, dtype), jnp.int32(0), jnp.int32(0))


def replay_add(replay: Replay, states, actions: jax.Array) -> Replay:
    """Append a block of transitions (leading axis = time), overwriting the oldest."""
    capacity = replay.actions.shape[0]
    n = actions.shape[0]
    idx = (replay.ptr + jnp.arange(n)) % capacity
    new_states = jax.tree_util.tree_map(lambda buf, x: buf.at[idx].set(x), replay.states, states)
    return Replay(
        new_states,
        replay.actions.at[idx].set(actions),
        jnp.minimum(replay.size + n, capacity),
        (replay.ptr + n) % capacity,
    )


def replay_sample(replay: Replay, key: jax.Array, batch_size: int) -> tuple[object, jax.Array]:
    """Uniform sample with replacement, as openai/maddpg's ``make_index``."""
    idx = prng.randint(key, (batch_size,), replay.size)
    return jax.tree_util.tree_map(lambda x: x[idx], replay.states), replay.actions[idx]
