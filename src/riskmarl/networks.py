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


def mlp_apply(layers: list[dict], x) -> jax.Array:
    """ReLU hidden layers, linear output; ``x`` an array or its parts (see ``chain``)."""
    return chain(layers, x)


def chain(layers: list[dict], x, relu_first: bool = False, add: jax.Array | None = None) -> jax.Array:
    """``L_n(...L_1(x))`` with ``L_l(h) = act_l(h) @ w_l + b_l``, act_l the ReLU for l > 1 and
    for l = 1 if ``relu_first``, and ``add`` (of L_1's output shape) added to L_1's output if
    given: the rest of a first layer formed in parts. ``x`` is an array, or its parts side by
    side: a sequence of arrays with the same rows, or ``(array, start, stop)`` windows of their
    columns, whose concatenation is the input (a critic's, of every agent's observation and
    action). On the native kernels (where ``kernels.chain_applies``) in one call per pass, which
    reads the parts where they lie, not their concatenation, and keeps each chunk of rows in
    cache through all the layers; else layer by layer, the first as a sum over the parts."""
    parts = kernels.parts(x)
    if not layers:
        return jnp.concatenate([x[..., start:stop] for x, start, stop in parts], axis=-1)
    inputs, windows = _split(parts)
    if kernels.chain_applies(parts, layers) and (add is None or add.shape == inputs[0].shape[:-1] + layers[0]["b"].shape):
        return _chain_in_one_call(layers, inputs, add, windows, relu_first)
    return _layer_by_layer(layers, inputs, add, windows, relu_first)


def _layer_by_layer(layers, inputs, add, windows, relu_first):
    first, *rest = layers
    (start, stop) = windows[0]
    h = dense(inputs[0][..., start:stop], first["w"][: stop - start], first["b"], relu_in=relu_first, add=add)
    row = stop - start
    for x, (start, stop) in zip(inputs[1:], windows[1:]):  # the first layer's product, part by part
        part = x[..., start:stop]
        h = h + (jax.nn.relu(part) if relu_first else part) @ first["w"][row : row + stop - start]
        row += stop - start
    for layer in rest:
        h = dense(h, layer["w"], layer["b"], relu_in=True)
    return h


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _chain_in_one_call(layers, inputs, add, windows, relu_first):
    return kernels.chain_forward(_zip(inputs, windows), layers, relu_first, keep=False, add=add)[0]


def _split(parts):
    """The parts' arrays (differentiated) and their windows (static)."""
    return tuple(x for x, _, _ in parts), tuple((start, stop) for _, start, stop in parts)


def _zip(inputs, windows):
    return [(x, start, stop) for x, (start, stop) in zip(inputs, windows)]


def _chain_in_one_call_fwd(layers, inputs, add, windows, relu_first):
    values = jax.tree_util.tree_map(lambda p: p.value, (layers, inputs, add))
    perturbed = [i for i, x in enumerate(inputs) if x.perturbed]
    whole = all(windows[i] == (0, inputs[i].value.shape[-1]) for i in perturbed)
    if (add is not None and add.perturbed) or len(perturbed) > 1 or not whole:
        # gradients the kernels do not form (of an addend, of several parts or of a window of
        # one): layer by layer's
        return jax.vjp(lambda *a: _layer_by_layer(*a, windows, relu_first), *values)
    y, hidden = kernels.chain_forward(_zip(values[1], windows), values[0], relu_first, keep=True, add=values[2])
    params_perturbed = any(p.perturbed for p in jax.tree_util.tree_leaves(layers))
    dx_part = perturbed[0] if perturbed else None
    return y, (values[1], [layer["w"] for layer in values[0]], hidden, dx_part, params_perturbed)


def _chain_in_one_call_bwd(windows, relu_first, res, g):
    """The gradients asked for: of the parameters if any is trained, of the input's part that
    has a tangent if one has (none for observations or the critics' inputs, the own action's
    sample for the actor loss's critic); of ``add``, none (formed layer by layer where asked)."""
    if callable(res):
        return res(g)
    inputs, weights, hidden, dx_part, params_perturbed = res
    none = (None,) * len(inputs)
    if dx_part is None and not params_perturbed:
        return None, none, None
    dx, grads = kernels.chain_backward(_zip(inputs, windows), weights, hidden, g, relu_first, dx_part, params_perturbed)
    d_inputs = none if dx_part is None else none[:dx_part] + (dx,) + none[dx_part + 1 :]
    return (None if grads is None else [{"w": dw, "b": db} for dw, db in grads]), d_inputs, None


_chain_in_one_call.defvjp(_chain_in_one_call_fwd, _chain_in_one_call_bwd, symbolic_zeros=True)


def mlp_mse(layers: list[dict], x, y: jax.Array) -> jax.Array:
    """``mean((mlp_apply(layers, x)[..., 0] - y) ** 2)`` over the rows, ``x`` an array or its
    parts (see ``chain``): a critic's regression on its targets. Differentiated for the
    parameters alone (the targets and inputs are data), on the native kernels it is one call
    that forms the loss and its gradient together, each chunk of rows going forward and back
    while its activations are in cache."""
    parts = kernels.parts(x)
    inputs, windows = _split(parts)
    if kernels.regression_applies(parts, layers, y):
        return _mse_in_one_call(layers, inputs, y, windows)
    return _mse(layers, inputs, y, windows)


def _mse(layers, inputs, y, windows):
    return jnp.mean((mlp_apply(layers, _zip(inputs, windows))[..., 0] - y) ** 2)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def _mse_in_one_call(layers, inputs, y, windows):
    return _mse(layers, inputs, y, windows)


def _mse_in_one_call_fwd(layers, inputs, y, windows):
    values = jax.tree_util.tree_map(lambda p: p.value, (layers, inputs, y))
    if any(x.perturbed for x in inputs) or y.perturbed:  # gradients the one-pass kernel does not form: autodiff's
        loss, vjp = jax.vjp(lambda *a: _mse(*a, windows), *values)
        return loss, vjp
    loss, grads = kernels.chain_regression(_zip(values[1], windows), values[0], values[2])
    return loss, [{"w": dw, "b": db} for dw, db in grads]


def _mse_in_one_call_bwd(windows, res, g):
    if callable(res):
        return res(g)
    return jax.tree_util.tree_map(lambda d: g * d, res), (None,) * len(windows), None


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
