"""Multi-layer perceptrons as plain parameter pytrees (no framework needed)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from riskmarl import kernels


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
    return chain(layers, x)


def chain(layers: list[dict], x: jax.Array, relu_first: bool = False, add: jax.Array | None = None) -> jax.Array:
    """``L_n(...L_1(x))`` with ``L_l(h) = act_l(h) @ w_l + b_l``, act_l the ReLU for l > 1 and
    for l = 1 if ``relu_first``, and ``add`` (of L_1's output shape) added to L_1's output if
    given: the rest of a first layer formed in parts. On the native kernels (where
    ``kernels.chain_applies``) in one call per pass, which keeps each chunk of rows in cache
    through all the layers; else layer by layer."""
    if not layers:
        return x
    if kernels.chain_applies(x, layers) and (add is None or add.shape == x.shape[:-1] + layers[0]["b"].shape):
        return _chain_in_one_call(layers, x, add, relu_first)
    return _layer_by_layer(layers, x, add, relu_first)


def _layer_by_layer(layers, x, add, relu_first):
    for i, layer in enumerate(layers):
        x = dense(x, layer["w"], layer["b"], relu_in=relu_first or i > 0, add=add if i == 0 else None)
    return x


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def _chain_in_one_call(layers, x, add, relu_first):
    return kernels.chain_forward(x, layers, relu_first, keep=False, add=add)[0]


def _chain_in_one_call_fwd(layers, x, add, relu_first):
    values = jax.tree_util.tree_map(lambda p: p.value, (layers, x, add))
    if add is not None and add.perturbed:  # a gradient the kernels do not form: layer by layer's
        return jax.vjp(lambda *a: _layer_by_layer(*a, relu_first), *values)
    y, hidden = kernels.chain_forward(values[1], values[0], relu_first, keep=True, add=values[2])
    params_perturbed = any(p.perturbed for p in jax.tree_util.tree_leaves(layers))
    return y, (values[1], [layer["w"] for layer in values[0]], hidden, x.perturbed, params_perturbed)


def _chain_in_one_call_bwd(relu_first, res, g):
    """The gradients asked for: of the parameters if any is trained, of the input if it has a
    tangent (not for observations or the critics' inputs); of ``add``, none (formed layer by
    layer where asked)."""
    if callable(res):
        return res(g)
    x, weights, hidden, x_perturbed, params_perturbed = res
    if not (x_perturbed or params_perturbed):
        return None, None, None
    dx, grads = kernels.chain_backward(x, weights, hidden, g, relu_first, x_perturbed, params_perturbed)
    return (None if grads is None else [{"w": dw, "b": db} for dw, db in grads]), dx, None


_chain_in_one_call.defvjp(_chain_in_one_call_fwd, _chain_in_one_call_bwd, symbolic_zeros=True)


def mlp_mse(layers: list[dict], x: jax.Array, y: jax.Array) -> jax.Array:
    """``mean((mlp_apply(layers, x)[..., 0] - y) ** 2)`` over the rows: a critic's regression on
    its targets. Differentiated for the parameters alone (the targets and inputs are data), on
    the native kernels it is one call that forms the loss and its gradient together, each chunk
    of rows going forward and back while its activations are in cache."""
    if kernels.regression_applies(x, layers, y):
        return _mse_in_one_call(layers, x, y)
    return _mse(layers, x, y)


def _mse(layers, x, y):
    return jnp.mean((mlp_apply(layers, x)[..., 0] - y) ** 2)


@jax.custom_vjp
def _mse_in_one_call(layers, x, y):
    return _mse(layers, x, y)


def _mse_in_one_call_fwd(layers, x, y):
    values = jax.tree_util.tree_map(lambda p: p.value, (layers, x, y))
    if x.perturbed or y.perturbed:  # gradients the one-pass kernel does not form: autodiff's
        loss, vjp = jax.vjp(_mse, *values)
        return loss, vjp
    loss, grads = kernels.chain_regression(values[1], values[0], values[2])
    return loss, [{"w": dw, "b": db} for dw, db in grads]


def _mse_in_one_call_bwd(res, g):
    if callable(res):
        return res(g)
    return jax.tree_util.tree_map(lambda d: g * d, res), None, None


_mse_in_one_call.defvjp(_mse_in_one_call_fwd, _mse_in_one_call_bwd, symbolic_zeros=True)


def dense(x: jax.Array, w: jax.Array, b: jax.Array, relu_in: bool = False, add: jax.Array | None = None) -> jax.Array:
    """``act(x) @ w + b`` over any leading axes of ``x``, act = ReLU if ``relu_in`` else the
    identity, plus ``add`` (of the output's shape) if given: the rest of a pre-activation formed
    in parts. The ReLU belongs to the input so that both passes fuse it into a product: the
    forward pass applies it as it reads ``x``, the backward pass masks ``dx`` as it writes it."""
    return _dense(x, w, b, add, relu_in)


def _forward(x, w, b, add, relu_in):
    """The layer's output and what its backward pass keeps: x for the native kernels, act(x)
    for XLA's (which then need not form it again)."""
    if kernels.applies(x, w, b):
        return kernels.forward(x, w, b, relu_in, add), x
    a = jax.nn.relu(x) if relu_in else x
    out = a @ w + b
    return (out if add is None else out + add), a


@functools.partial(jax.custom_vjp, nondiff_argnums=(4,))
def _dense(x, w, b, add, relu_in):
    return _forward(x, w, b, add, relu_in)[0]


def _dense_fwd(x, w, b, add, relu_in):
    out, kept = _forward(x.value, w.value, b.value, None if add is None else add.value, relu_in)
    return out, (kept, w.value, b.value, x.perturbed, w.perturbed, b.perturbed, add is not None and add.perturbed)


def _dense_bwd(relu_in, res, g):
    """Autodiff's gradients, by the native kernels where they apply, else formed as XLA:CPU does
    them fastest: a layer narrower than its input (64 -> 5 or 1) gets its weight gradient as
    (g^T x)^T, 7x faster for batch 1024 than x^T g (README, Performance); the barrier keeps XLA
    from folding the transpose back. Gradients of inputs without a tangent (observations, the
    critics' inputs) are not formed at all."""
    xa, w, b, x_perturbed, w_perturbed, b_perturbed, add_perturbed = res  # x or act(x), as _forward kept it
    lead = tuple(range(xa.ndim - 1))
    dx = dw = db = None
    if kernels.applies(xa, w, b) and (x_perturbed or w_perturbed):
        dx, dw, db = kernels.backward(xa, w, g, relu_in, x_perturbed, w_perturbed)
    else:
        if w_perturbed and w.shape[1] < w.shape[0]:
            dw = jax.lax.optimization_barrier(jnp.tensordot(g, xa, axes=(lead, lead))).T
        elif w_perturbed:
            dw = jnp.tensordot(xa, g, axes=(lead, lead))
        if x_perturbed:
            dx = g @ w.T
            dx = jnp.where(xa > 0, dx, 0.0) if relu_in else dx
    if b_perturbed and db is None:
        db = g.sum(lead)
    return dx, dw, (db if b_perturbed else None), (g if add_perturbed else None)


_dense.defvjp(_dense_fwd, _dense_bwd, symbolic_zeros=True)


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
