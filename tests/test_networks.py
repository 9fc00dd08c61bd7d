"""The MLP layers' hand-written forward and backward passes, by XLA and by the native CPU
kernels (riskmarl.kernels), give autodiff's outputs and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl import kernels
from riskmarl.networks import dense, mlp_apply, mlp_init
from riskmarl.xla_options import training_compiler_options


@pytest.fixture(params=["xla", "native"])
def path(request, monkeypatch):
    """Run the test with the native kernels off, then on (they must build on an AVX-512 machine)."""
    monkeypatch.setenv(kernels.SWITCH, "1" if request.param == "native" else "0")
    kernels.available.cache_clear()
    if request.param == "native" and not kernels.available():
        pytest.skip("native kernels need x86-64 with AVX-512 and a C++ compiler")
    yield request.param
    kernels.available.cache_clear()


def _reference(x, w, b, relu_in=False):
    return (jax.nn.relu(x) if relu_in else x) @ w + b


def _close(got, want, scale=1.0):
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * scale)


@pytest.mark.parametrize("k, n", [(64, 5), (64, 1), (19, 64), (8, 8), (64, 64), (37, 70), (5, 16)])
@pytest.mark.parametrize("lead", [(70,), (3, 33), (1,)])
@pytest.mark.parametrize("relu_in", [False, True])
def test_dense_gradients_equal_autodiffs(k, n, lead, relu_in, path):
    kx, kw, kb, kg = jax.random.split(jax.random.PRNGKey(0), 4)
    x = jax.random.normal(kx, lead + (k,))
    w = jax.random.normal(kw, (k, n))
    b = jax.random.normal(kb, (n,))
    g = jax.random.normal(kg, lead + (n,))
    native = path == "native" and n >= kernels.MIN_WIDTH and np.prod(lead) >= kernels.MIN_ROWS
    assert kernels.applies(x, w, b) == native
    _close(dense(x, w, b, relu_in), _reference(x, w, b, relu_in), np.sqrt(k))
    for argnums in [(0, 1, 2), (1, 2), (0,), (2,)]:
        got = jax.grad(lambda *a: jnp.sum(dense(*a, relu_in) * g), argnums=argnums)(x, w, b)
        want = jax.grad(lambda *a: jnp.sum(_reference(*a, relu_in) * g), argnums=argnums)(x, w, b)
        for a, e in zip(got, want):
            _close(a, e, np.sqrt(max(lead[-1], n)))


def test_dense_under_nested_vmap_with_shared_operands(path):
    """As the actor loss uses it: an outer vmap over seeds (everything batched) and an inner one
    over action samples that batches x but shares w and b, so the kernels see broadcast batch
    axes and the gradients of the shared operands are summed over the inner axis."""
    seeds, samples, rows, k, n = 3, 4, 80, 64, 64
    ks = jax.random.split(jax.random.PRNGKey(3), 4)
    x = jax.random.normal(ks[0], (seeds, samples, rows, k))
    w = jax.random.normal(ks[1], (seeds, k, n)) / 8
    b = jax.random.normal(ks[2], (seeds, n))
    g = jax.random.normal(ks[3], (seeds, samples, rows, n))

    def loss(apply):
        inner = lambda x, w, b, g: jnp.sum(jax.vmap(lambda xi, gi: apply(xi, w, b, True) * gi)(x, g))  # noqa: E731
        return jax.jit(jax.vmap(jax.value_and_grad(inner, argnums=(0, 1, 2))))(x, w, b, g)

    (got_v, got_g), (want_v, want_g) = loss(dense), loss(_reference)
    _close(got_v, want_v, 100.0)
    for a, e in zip(got_g, want_g):
        _close(a, e, 30.0)


def test_mlp_gradients_under_vmap_and_jit_equal_autodiffs(path):
    """The way the trainer uses it: per-seed parameters under vmap, compiled with the training
    program's options."""
    seeds, batch = 3, 100
    params = jax.vmap(lambda k: mlp_init(k, (10, 16, 16, 5), jnp.float32))(jax.random.split(jax.random.PRNGKey(1), seeds))
    x = jax.random.normal(jax.random.PRNGKey(2), (seeds, batch, 10))

    def reference_apply(layers, x):
        for layer in layers[:-1]:
            x = jax.nn.relu(x @ layer["w"] + layer["b"])
        return x @ layers[-1]["w"] + layers[-1]["b"]

    def grads(apply):
        loss = lambda p, x: jnp.sum(jnp.sin(apply(p, x)))  # noqa: E731
        return jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))), compiler_options=training_compiler_options())(params, x)

    for a, e in zip(jax.tree_util.tree_leaves(grads(mlp_apply)), jax.tree_util.tree_leaves(grads(reference_apply))):
        _close(a, e)


def test_native_kernels_are_deterministic(path):
    """Same inputs, bitwise the same gradients (the split into tasks depends on shapes only)."""
    x = jax.random.normal(jax.random.PRNGKey(4), (2, 1000, 64))  # 1000 rows: chunks of 256 and a partial one
    w = jax.random.normal(jax.random.PRNGKey(5), (2, 64, 64))
    b = jnp.zeros((2, 64))
    f = jax.jit(jax.vmap(jax.grad(lambda x, w, b: jnp.sum(jnp.sin(dense(x, w, b, True))), argnums=(0, 1, 2))))
    first = f(x, w, b)
    for _ in range(3):
        for a, e in zip(f(x, w, b), first):
            np.testing.assert_array_equal(a, e)
