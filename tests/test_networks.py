"""The MLP layers' hand-written backward pass gives autodiff's gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl.networks import dense, mlp_apply, mlp_init
from riskmarl.xla_options import training_compiler_options


def _reference(x, w, b):
    return x @ w + b


@pytest.mark.parametrize("k, n", [(64, 5), (64, 1), (19, 64), (8, 8)])
@pytest.mark.parametrize("lead", [(32,), (3, 32)])
def test_dense_gradients_equal_autodiffs(k, n, lead):
    kx, kw, kb, kg = jax.random.split(jax.random.PRNGKey(0), 4)
    x = jax.random.normal(kx, lead + (k,))
    w = jax.random.normal(kw, (k, n))
    b = jax.random.normal(kb, (n,))
    g = jax.random.normal(kg, lead + (n,))
    for argnums in [(0, 1, 2), (1, 2), (0,)]:
        got = jax.grad(lambda *a: jnp.sum(dense(*a) * g), argnums=argnums)(x, w, b)
        want = jax.grad(lambda *a: jnp.sum(_reference(*a) * g), argnums=argnums)(x, w, b)
        for a, e in zip(got, want):
            np.testing.assert_allclose(a, e, rtol=1e-5, atol=1e-4)


def test_mlp_gradients_under_vmap_and_jit_equal_autodiffs():
    """The way the trainer uses it: per-seed parameters under vmap, compiled with the training
    program's options."""
    seeds, batch = 3, 64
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
        np.testing.assert_allclose(a, e, rtol=1e-5, atol=1e-5)
