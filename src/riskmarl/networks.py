"""Multi-layer perceptrons as plain parameter pytrees (no framework needed)."""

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
    """ReLU hidden layers, linear output."""
    for layer in layers[:-1]:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ layers[-1]["w"] + layers[-1]["b"]


def mlp_flops(sizes: tuple[int, ...], batch: int, weight_grad: bool = False, input_grad: bool = False) -> int:
    """Matmul FLOPs (2 per multiply-add) of a forward pass over ``batch`` rows, plus the
    backward pass: weight gradients if ``weight_grad``; input gradients of every layer but
    the first whenever anything is differentiated, and of the first if ``input_grad``."""
    layers = [2 * batch * a * b for a, b in zip(sizes[:-1], sizes[1:])]
    total = sum(layers)
    if weight_grad:
        total += sum(layers)
    if weight_grad or input_grad:
        total += sum(layers[1:]) + (layers[0] if input_grad else 0)
    return total
