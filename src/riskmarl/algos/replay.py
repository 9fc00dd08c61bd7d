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
    returns_so_far: jax.Array | None = None
    """(capacity, A): every agent's discounted return of its episode before the transition
    (only where CVaR's augmented state needs it; None otherwise)."""


def replay_init(template_state, action_shape: tuple[int, ...], capacity: int, dtype,
                returns_so_far: bool = False) -> Replay:
    states = jax.tree_util.tree_map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype), template_state)
    so_far = jnp.zeros((capacity, action_shape[0]), dtype) if returns_so_far else None
    return Replay(states, jnp.zeros((capacity,) + action_shape, dtype), jnp.int32(0), jnp.int32(0), so_far)


def replay_add(replay: Replay, states, actions: jax.Array, returns_so_far: jax.Array | None = None) -> Replay:
    """Append a block of transitions (leading axis = time), overwriting the oldest."""
    capacity = replay.actions.shape[0]
    n = actions.shape[0]
    idx = (replay.ptr + jnp.arange(n)) % capacity
    put = lambda buf, x: buf.at[idx].set(x)  # noqa: E731
    return Replay(
        jax.tree_util.tree_map(put, replay.states, states),
        put(replay.actions, actions),
        jnp.minimum(replay.size + n, capacity),
        (replay.ptr + n) % capacity,
        None if replay.returns_so_far is None else put(replay.returns_so_far, returns_so_far),
    )


def replay_sample(replay: Replay, key: jax.Array, batch_size: int) -> tuple[object, jax.Array, jax.Array | None]:
    """Uniform sample with replacement, as openai/maddpg's ``make_index``: states, actions and
    the returns so far (None where not stored)."""
    idx = prng.randint(key, (batch_size,), replay.size)
    so_far = None if replay.returns_so_far is None else replay.returns_so_far[idx]
    return jax.tree_util.tree_map(lambda x: x[idx], replay.states), replay.actions[idx], so_far


def replay_map_slots(replay: Replay, fn) -> Replay:
    """``fn`` applied to every per-transition array of the buffer (states, actions, the returns
    so far), each with its slots on axis ``fn`` expects; the counters unchanged."""
    so_far = None if replay.returns_so_far is None else fn(replay.returns_so_far)
    return dataclasses.replace(replay, states=jax.tree_util.tree_map(fn, replay.states), actions=fn(replay.actions),
                               returns_so_far=so_far)
