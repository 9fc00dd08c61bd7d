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
    tracked: object = None
    """What the risk measure tracked along the episode before each transition, e.g. (capacity, A)
    for CVaR's return so far; None where it tracks nothing."""


def replay_init(template_state, action_shape: tuple[int, ...], capacity: int, dtype, tracked=None) -> Replay:
    """An empty buffer for states like ``template_state`` and, beside each, values like ``tracked``."""
    slots = lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.result_type(x))  # noqa: E731
    return Replay(jax.tree_util.tree_map(slots, template_state), jnp.zeros((capacity,) + action_shape, dtype),
                  jnp.int32(0), jnp.int32(0), jax.tree_util.tree_map(slots, tracked))


def replay_add(replay: Replay, states, actions: jax.Array, tracked=None) -> Replay:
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
        jax.tree_util.tree_map(put, replay.tracked, tracked),
    )


def replay_sample(replay: Replay, key: jax.Array, batch_size: int) -> tuple[object, jax.Array, object]:
    """Uniform sample with replacement, as openai/maddpg's ``make_index``: states, actions and
    what was tracked (None where nothing is)."""
    idx = prng.randint(key, (batch_size,), replay.size)
    take = lambda x: x[idx]  # noqa: E731
    return jax.tree_util.tree_map(take, replay.states), replay.actions[idx], jax.tree_util.tree_map(take, replay.tracked)


def replay_map_slots(replay: Replay, fn) -> Replay:
    """``fn`` applied to every per-transition array of the buffer (states, actions, what was
    tracked), each with its slots on axis ``fn`` expects; the counters unchanged."""
    return dataclasses.replace(replay, states=jax.tree_util.tree_map(fn, replay.states), actions=fn(replay.actions),
                               tracked=jax.tree_util.tree_map(fn, replay.tracked))
