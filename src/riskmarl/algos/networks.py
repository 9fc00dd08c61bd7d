"""Multi-layer perceptrons as plain parameter pytrees: ``x @ w + b``, ReLU between, autodiff."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def mlp_init(key: jax.Array, sizes: tuple[int, ...], dtype) -> list[dict]:
    """Glorot-uniform weights and zero biases, like tf.contrib fully_connected (openai/maddpg)."""
    layers = []
    for k, (fan_in, fan_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        limit = jnp.sqrt(6.0 / (fan_in + fan_out)).astype(dtype)
        w = jax.random.uniform(k, (fan_in, fan_out), dtype, -limit, limit)
        layers.append({"w": w, "b": jnp.zeros((fan_out,), dtype)})
    return layers


def mlp_apply(layers: list[dict], x: jax.Array) -> jax.Array:
    """ReLU hidden layers, linear output, over any leading axes of ``x``."""
    first, *rest = layers
    return mlp_above(rest, x @ first["w"] + first["b"])


def mlp_above(layers: list[dict], h: jax.Array) -> jax.Array:
    """The layers of an MLP above its first, from the first layer's pre-activation ``h``."""
    for layer in layers:
        h = jax.nn.relu(h) @ layer["w"] + layer["b"]
    return h
