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
    return mlp_from_first(layers, dense(x, layers[0]["w"], layers[0]["b"]))


def mlp_from_first(layers: list[dict], pre: jax.Array) -> jax.Array:
    """The MLP's output from its first layer's pre-activation ``x @ w + b``, for callers that
    form that product their own way."""
    for layer in layers[1:]:
        pre = dense(jax.nn.relu(pre), layer["w"], layer["b"])
    return pre


@jax.custom_vjp
def dense(x: jax.Array, w: jax.Array, b: jax.Array) -> jax.Array:
    """``x @ w + b`` over any leading axes of ``x``, with the backward pass below."""
    return x @ w + b


def _dense_fwd(x, w, b):
    return x.value @ w.value + b.value, (x.value, w.value, x.perturbed, w.perturbed, b.perturbed)


def _dense_bwd(res, g):
    """Autodiff's gradients, formed as XLA:CPU does them fastest: a layer narrower than its input
    (64 -> 5 or 1) gets its weight gradient as (g^T x)^T, 7x faster for batch 1024 than x^T g
    (README, Performance); the barrier keeps XLA from folding the transpose back. Gradients of
    inputs without a tangent (observations, the critics' inputs) are not formed at all."""
    x, w, x_perturbed, w_perturbed, b_perturbed = res
    lead = tuple(range(x.ndim - 1))
    dw = None
    if w_perturbed and w.shape[1] < w.shape[0]:
        dw = jax.lax.optimization_barrier(jnp.tensordot(g, x, axes=(lead, lead))).T
    elif w_perturbed:
        dw = jnp.tensordot(x, g, axes=(lead, lead))
    return (g @ w.T if x_perturbed else None), dw, (g.sum(lead) if b_perturbed else None)


dense.defvjp(_dense_fwd, _dense_bwd, symbolic_zeros=True)


def mlp_matmuls(sizes: tuple[int, ...], batch: int, weight_grad: bool = False, input_grad: bool = False) -> list:
    """The matrix products of a forward pass over ``batch`` rows and of its backward pass, as
    (kind, rows, k, n): forward x @ W is ("forward", batch, in, out); the backward pass has
    weight gradients x^T @ dy ("weight_grad", batch, in, out) if ``weight_grad``, and input
    gradients dy @ W^T ("input_grad", batch, in, out) of every layer but the first whenever
    anything is differentiated, and of the first if ``input_grad``."""
    layers = list(zip(sizes[:-1], sizes[1:]))
    out = [("forward", batch, k, n) for k, n in layers]
    if weight_grad:
        out += [("weight_grad", batch, k, n) for k, n in layers]
    if weight_grad or input_grad:
        out += [("input_grad", batch, k, n) for k, n in layers[0 if input_grad else 1 :]]
    return out


def matmul_flops(matmuls: list) -> int:
    """FLOPs of (kind, rows, k, n) products, 2 per multiply-add."""
    return sum(2 * rows * k * n for _, rows, k, n in matmuls)
