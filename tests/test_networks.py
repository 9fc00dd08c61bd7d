"""The MLP layers' hand-written forward and backward passes, by XLA and by the native CPU
kernels (riskmarl.kernels), give autodiff's outputs and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl import kernels
from riskmarl.networks import chain, dense, mlp_apply, mlp_init, mlp_mse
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


@pytest.mark.parametrize("k, n", [(64, 5), (64, 1), (19, 64), (8, 8), (64, 64), (37, 70), (5, 16), (37, 15), (20, 3)])
@pytest.mark.parametrize("lead", [(70,), (3, 33), (1,)])
@pytest.mark.parametrize("relu_in", [False, True])
def test_dense_gradients_equal_autodiffs(k, n, lead, relu_in, path):
    kx, kw, kb, kg = jax.random.split(jax.random.PRNGKey(0), 4)
    x = jax.random.normal(kx, lead + (k,))
    w = jax.random.normal(kw, (k, n))
    b = jax.random.normal(kb, (n,))
    g = jax.random.normal(kg, lead + (n,))
    native = path == "native" and np.prod(lead) >= kernels.MIN_ROWS
    assert kernels.applies(x, w, b) == native
    _close(dense(x, w, b, relu_in), _reference(x, w, b, relu_in), np.sqrt(k))
    for argnums in [(0, 1, 2), (1, 2), (0,), (2,)]:
        got = jax.grad(lambda *a: jnp.sum(dense(*a, relu_in) * g), argnums=argnums)(x, w, b)
        want = jax.grad(lambda *a: jnp.sum(_reference(*a, relu_in) * g), argnums=argnums)(x, w, b)
        for a, e in zip(got, want):
            _close(a, e, np.sqrt(max(lead[-1], n)))


@pytest.mark.parametrize("n", [64, 5])
def test_dense_under_nested_vmap_with_shared_operands(n, path):
    """As the actor loss uses it: an outer vmap over seeds (everything batched) and an inner one
    over action samples that batches x but shares w and b, so the kernels see broadcast batch
    axes and the gradients of the shared operands are summed over the inner axis."""
    seeds, samples, rows, k = 3, 4, 80, 64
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


@pytest.mark.parametrize("k, n", [(5, 64), (64, 5), (37, 70)])
@pytest.mark.parametrize("relu_in", [False, True])
def test_dense_with_an_addend_equals_autodiffs(k, n, relu_in, path):
    """``add`` completes a pre-activation formed in parts (the actor loss's critics): under a vmap
    over seeds its gradient is the output's, and the others are as without it."""
    ks = jax.random.split(jax.random.PRNGKey(6), 5)
    x, w, b = (jax.random.normal(ks[0], (3, 100, k)), jax.random.normal(ks[1], (3, k, n)), jax.random.normal(ks[2], (3, n)))
    add, g = jax.random.normal(ks[3], (3, 100, n)), jax.random.normal(ks[4], (3, 100, n))

    def run(apply):
        loss = lambda x, w, b, a, g: jnp.sum(apply(x, w, b, a) * g)  # noqa: E731
        return jax.jit(jax.vmap(jax.value_and_grad(loss, argnums=(0, 1, 2, 3))))(x, w, b, add, g)

    (got_v, got_g), (want_v, want_g) = (run(lambda x, w, b, a: dense(x, w, b, relu_in, add=a)),
                                        run(lambda x, w, b, a: _reference(x, w, b, relu_in) + a))
    _close(got_v, want_v, 100.0)
    for a, e in zip(got_g, want_g):
        _close(a, e, 30.0)
    only_x = jax.vmap(jax.grad(lambda x, w, b, a, g: jnp.sum(dense(x, w, b, relu_in, add=a) * g)))(x, w, b, add, g)
    _close(only_x, want_g[0], 30.0)


def _layer_by_layer(layers, x, relu_first=False):
    for i, layer in enumerate(layers):
        x = _reference(x, layer["w"], layer["b"], relu_first or i > 0)
    return x


@pytest.mark.parametrize("sizes, lead", [
    ((8, 64, 64, 5), ()),  # an environment frame's row per seed: the calling thread alone
    ((19, 64, 64, 1), (3,)),
    ((10, 16, 70, 3), (2, 5)),
    ((7, 5), (1,)),
    ((4, 20, 20, 20, 20, 2), ()),
    ((37, 64, 64, 1), (1000,)),  # chunks of 256 rows and a partial one
    ((12, 64, 64, 5), (2, 300)),
])
@pytest.mark.parametrize("seeds", [3, 5])  # per chunk with partial sums (< 4 batch elements), per element
@pytest.mark.parametrize("relu_first", [False, True])
def test_chain_equals_layer_by_layer(sizes, lead, seeds, relu_first, path):
    """A whole MLP in one call per pass (riskmarl.kernels.chain_forward, chain_backward), as the
    trainer runs it (vmapped over seeds, jitted): the outputs and every gradient of the layers
    formed one by one, with or without a ReLU on the input (an MLP's layers above its first)."""
    params = jax.vmap(lambda k: mlp_init(k, sizes, jnp.float32))(jax.random.split(jax.random.PRNGKey(7), seeds))
    params = jax.tree_util.tree_map(lambda p: p + 0.1, params)  # nonzero biases
    x = jax.random.normal(jax.random.PRNGKey(8), (seeds,) + lead + (sizes[0],))
    assert kernels.chain_applies(kernels.parts(x[0]), jax.tree_util.tree_map(lambda p: p[0], params)) == (path == "native")
    apply = lambda p, x: chain(p, x, relu_first)  # noqa: E731
    got = jax.jit(jax.vmap(apply))(params, x)
    want = jax.vmap(lambda p, x: _layer_by_layer(p, x, relu_first))(params, x)
    _close(got, want, 10.0)
    for argnums in [(0, 1), (0,), (1,)]:
        grads = lambda f: jax.jit(jax.vmap(jax.grad(lambda p, x: jnp.sum(jnp.sin(f(p, x))), argnums=argnums)))(params, x)  # noqa: E731
        for a, e in zip(jax.tree_util.tree_leaves(grads(apply)),
                        jax.tree_util.tree_leaves(grads(lambda p, x: _layer_by_layer(p, x, relu_first)))):
            _close(a, e, max(30.0, float(jnp.abs(e).max())))  # sums over up to 1000 rows: float32 rounding of the largest


@pytest.mark.parametrize("sizes, rows", [((37, 64, 64, 1), 1000), ((10, 16, 70, 1), 100), ((4, 20, 20, 20, 1), 300)])
@pytest.mark.parametrize("seeds", [3, 5])
def test_mlp_mse_equals_autodiffs(sizes, rows, seeds, path):
    """A critic's regression in one pass (riskmarl.kernels.chain_regression), vmapped and jitted
    as in the critic step: the loss and its gradients of the layer-by-layer formula, scaled by
    the loss's cotangent; with a gradient asked for the inputs too, autodiff's."""
    ks = jax.random.split(jax.random.PRNGKey(9), 3)
    params = jax.vmap(lambda k: mlp_init(k, sizes, jnp.float32))(jax.random.split(ks[0], seeds))
    params = jax.tree_util.tree_map(lambda p: p + 0.1, params)
    x = jax.random.normal(ks[1], (seeds, rows, sizes[0]))
    y = jax.random.normal(ks[2], (seeds, rows))
    assert kernels.regression_applies(kernels.parts(x[0]), jax.tree_util.tree_map(lambda p: p[0], params), y[0]) == (path == "native")
    want_loss = lambda p, x, y: 3.0 * jnp.mean((_layer_by_layer(p, x)[..., 0] - y) ** 2)  # noqa: E731
    got_loss = lambda p, x, y: 3.0 * mlp_mse(p, x, y)  # noqa: E731
    for argnums in [0, (0, 1, 2)]:
        (got_v, got_g), (want_v, want_g) = (jax.jit(jax.vmap(jax.value_and_grad(f, argnums=argnums)))(params, x, y)
                                            for f in (got_loss, want_loss))
        _close(got_v, want_v, 10.0)
        for a, e in zip(jax.tree_util.tree_leaves(got_g), jax.tree_util.tree_leaves(want_g)):
            _close(a, e, max(10.0, float(jnp.abs(e).max())))
    assert not kernels.regression_applies(kernels.parts(x[0]), mlp_init(ks[0], sizes[:-1] + (2,), jnp.float32), y[0]), "one output only"
    assert not kernels.regression_applies(kernels.parts(x[0]), jax.tree_util.tree_map(lambda p: p[0], params), y[0, :-1])


def test_chain_kernels_are_deterministic(path):
    """Same inputs, bitwise the same gradients, through the one-call MLP and the regression."""
    params = jax.vmap(lambda k: mlp_init(k, (37, 64, 64, 1), jnp.float32))(jax.random.split(jax.random.PRNGKey(4), 2))
    x = jax.random.normal(jax.random.PRNGKey(5), (2, 1000, 37))
    y = jax.random.normal(jax.random.PRNGKey(6), (2, 1000))
    f = jax.jit(jax.vmap(jax.grad(lambda p, x, y: jnp.sum(jnp.sin(mlp_apply(p, x))) + mlp_mse(p, x, y))))
    first = f(params, x, y)
    for _ in range(3):
        for a, e in zip(jax.tree_util.tree_leaves(f(params, x, y)), jax.tree_util.tree_leaves(first)):
            np.testing.assert_array_equal(a, e)


def test_a_nan_passes_through_the_relu(path):
    """A NaN in a hidden pre-activation reaches the output, as through XLA's ReLU, so that the
    trainer's NaN check sees it (a kernel's max(v, 0) would have turned it into 0)."""
    for sizes in [(8, 64, 64, 5), (8, 64, 5)]:  # the ReLU before a wide layer, and before a narrow one
        layers = mlp_init(jax.random.PRNGKey(0), sizes, jnp.float32)
        layers[0]["b"] = layers[0]["b"].at[0].set(jnp.nan)
        assert bool(jnp.isnan(mlp_apply(layers, jnp.ones((100, 8)))).all())
        assert bool(jnp.isnan(dense(jnp.full((100, 64), jnp.nan), layers[-1]["w"], layers[-1]["b"], True)).all())
        assert bool(jnp.isnan(jax.grad(lambda p: jnp.sum(mlp_apply(p, jnp.ones((100, 8)))))(layers)[-1]["w"]).any())


@pytest.mark.parametrize("rows", [1, 70])
def test_chain_under_nested_vmap_with_shared_parameters(rows, path):
    """As a rollout and the actor loss's samples run it: an outer vmap over seeds and inner ones
    over start states and samples that share the parameters (the kernels take those axes as
    rows), with gradients of the input alone and of the parameters too (per element there)."""
    seeds, states, samples = 3, 5, 4
    ks = jax.random.split(jax.random.PRNGKey(12), 2)
    params = jax.vmap(lambda k: mlp_init(k, (10, 64, 64, 5), jnp.float32))(jax.random.split(ks[0], seeds))
    x = jax.random.normal(ks[1], (seeds, states, samples, rows, 10))

    def run(apply, argnums):
        inner = lambda p, x: jnp.sum(jax.vmap(jax.vmap(lambda xi: jnp.sin(apply(p, xi))))(x))  # noqa: E731
        return jax.jit(jax.vmap(jax.value_and_grad(inner, argnums=argnums)))(params, x)

    for argnums in [1, (0, 1)]:
        (got_v, got_g), (want_v, want_g) = run(mlp_apply, argnums), run(_layer_by_layer, argnums)
        _close(got_v, want_v, 100.0)
        for a, e in zip(jax.tree_util.tree_leaves(got_g), jax.tree_util.tree_leaves(want_g)):
            _close(a, e, max(30.0, float(jnp.abs(e).max())))


@pytest.mark.parametrize("seeds", [3, 5])
def test_chain_with_an_addend_is_the_first_layer_in_parts(seeds, path):
    """As the actor loss forms critic i on its own action: the first layer's product split into
    the other columns' (``add``) and the own action's rows, in one chain with the layers above.
    Output and gradient of the own action as the whole MLP's; with a gradient asked for ``add``,
    autodiff's."""
    ks = jax.random.split(jax.random.PRNGKey(11), 3)
    params = jax.vmap(lambda k: mlp_init(k, (30, 64, 64, 1), jnp.float32))(jax.random.split(ks[0], seeds))
    x = jax.random.normal(ks[1], (seeds, 700, 30))
    own = slice(20, 25)

    def parts(p, x, a):  # a: the own action's five columns
        base = x @ p[0]["w"] + p[0]["b"] - x[..., own] @ p[0]["w"][own]
        layers = [{"w": p[0]["w"][own], "b": jnp.zeros_like(p[0]["b"])}, *p[1:]]
        return jnp.sum(jnp.sin(chain(layers, a, add=jax.lax.stop_gradient(base))))

    def whole(p, x, a):
        return jnp.sum(jnp.sin(_layer_by_layer(p, x.at[..., own].set(a))))

    a = x[..., own] + 0.5
    (got_v, got_g), (want_v, want_g) = (jax.jit(jax.vmap(jax.value_and_grad(f, argnums=2)))(params, x, a)
                                        for f in (parts, whole))
    _close(got_v, want_v, 10.0)
    _close(got_g, want_g, 10.0)

    def perturbed_add(p, h, c):
        return jnp.sum(jnp.sin(chain(p[1:], h, relu_first=True, add=c)))

    def reference(p, h, c):
        y = jax.nn.relu(h) @ p[1]["w"] + p[1]["b"] + c
        return jnp.sum(jnp.sin(jax.nn.relu(y) @ p[2]["w"] + p[2]["b"]))

    h, c = jax.random.normal(ks[2], (2, seeds, 700, 64))
    got, want = (jax.jit(jax.vmap(jax.grad(f, argnums=(0, 1, 2))))(params, h, c) for f in (perturbed_add, reference))
    for g_, w_ in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        _close(g_, w_, max(10.0, float(jnp.abs(w_).max())))


def test_chain_applies_to_chaining_float32_layers_only():
    layers = mlp_init(jax.random.PRNGKey(0), (8, 64, 5), jnp.float32)
    native = kernels.available()
    assert kernels.chain_applies(kernels.parts(jnp.ones((3, 8))), layers) == native, "few rows: on the calling thread"
    assert kernels.chain_applies(kernels.parts(jnp.ones((kernels.MIN_ROWS, 8))), layers) == native
    assert not kernels.chain_applies(kernels.parts(jnp.ones((3, 7))), layers), "shapes that do not chain"
    assert not kernels.chain_applies(kernels.parts(jnp.ones((3, 8), jnp.int32)), layers)
    assert not kernels.chain_applies(kernels.parts(jnp.ones((3, 8))), []), "no layers"
    assert not kernels.chain_applies(kernels.parts(jnp.ones((3, 8))), mlp_init(jax.random.PRNGKey(0), (8,) * 10, jnp.float32))
    assert kernels.chain_applies([(jnp.ones((3, 5)), 0, 5), (jnp.ones((3, 9)), 6, 9)], layers) == native, "in parts"
    assert not kernels.chain_applies([(jnp.ones((3, 5)), 0, 5), (jnp.ones((4, 3)), 0, 3)], layers), "rows differ"
    assert not kernels.chain_applies([(jnp.ones((3, 8)), 2, 10)], layers), "a window past the columns"
    assert not kernels.chain_applies([jnp.ones((3, 1))] * 8 + [(jnp.ones((3, 1)), 0, 0)], layers), "an empty window"
    assert not kernels.chain_applies(kernels.parts([jnp.ones((3, 1))] * (kernels.MAX_PARTS + 1)),
                                     mlp_init(jax.random.PRNGKey(0), (9, 64, 5), jnp.float32)), "too many parts"


def _input_in_parts(seeds, rows):
    """A critic's input as the trainer hands it over, for agent 1 of 3 on its own action: two
    observations, the joint action's columns before and after agent 1's, and its own (B, 5)."""
    ks = jax.random.split(jax.random.PRNGKey(13), 4)
    obs = [jax.random.normal(ks[0], (seeds, rows, 23)), jax.random.normal(ks[1], (seeds, rows, 12))]
    joint, own = jax.random.normal(ks[2], (seeds, rows, 15)), jax.random.normal(ks[3], (seeds, rows, 5))
    windows = lambda o, j, a: [*o, (j, 0, 5), a, (j, 10, 15)]  # noqa: E731
    concat = lambda o, j, a: jnp.concatenate([*o, j[..., :5], a, j[..., 10:]], axis=-1)  # noqa: E731
    return (obs, joint, own), windows, concat


@pytest.mark.parametrize("seeds, rows", [(3, 700), (5, 300), (4, 1)])
def test_chain_on_an_input_in_parts_is_on_its_concatenation(seeds, rows, path):
    """A critic's input in parts (observations, windows of the joint action, the own action) as
    its concatenation: the output, the gradient of the own action (the actor loss's), of the
    parameters and, with two parts perturbed, of both. On the native kernels, which read the
    parts where they lie, the output and the own action's gradient are bitwise the
    concatenation's, the columns being summed in the same order."""
    (obs, joint, own), windows, concat = _input_in_parts(seeds, rows)
    params = jax.vmap(lambda k: mlp_init(k, (50, 64, 64, 1), jnp.float32))(jax.random.split(jax.random.PRNGKey(14), seeds))
    params = jax.tree_util.tree_map(lambda p: p + 0.05, params)
    assert kernels.chain_applies(kernels.parts(windows(*(jax.tree_util.tree_map(lambda x: x[0], (obs, joint, own))))),
                                 jax.tree_util.tree_map(lambda p: p[0], params)) == (path == "native")
    run = lambda f, argnums: jax.jit(jax.vmap(jax.value_and_grad(  # noqa: E731
        lambda p, o, j, a: jnp.sum(jnp.sin(mlp_apply(p, f(o, j, a)))), argnums=argnums)))(params, obs, joint, own)
    (got_v, got_a), (want_v, want_a) = run(windows, 3), run(concat, 3)
    if path == "native":
        np.testing.assert_array_equal(got_v, want_v)
        np.testing.assert_array_equal(got_a, want_a)
    _close(got_v, want_v, 10.0)
    _close(got_a, want_a, 10.0)
    for argnums in [0, (0, 3), (1, 3), (2,)]:  # parameters; with the own action; a window and a part
        (_, got), (_, want) = run(windows, argnums), run(concat, argnums)
        for a, e in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
            _close(a, e, max(30.0, float(jnp.abs(e).max())))


@pytest.mark.parametrize("seeds", [3, 5])
def test_mlp_mse_on_an_input_in_parts_is_on_its_concatenation(seeds, path):
    """The critic's regression on its input in parts: the loss and parameter gradients of the
    concatenation (bitwise on the native kernels), and with the inputs perturbed, autodiff's."""
    (obs, joint, own), windows, concat = _input_in_parts(seeds, 700)
    params = jax.vmap(lambda k: mlp_init(k, (50, 64, 64, 1), jnp.float32))(jax.random.split(jax.random.PRNGKey(15), seeds))
    y = jax.random.normal(jax.random.PRNGKey(16), (seeds, 700))
    run = lambda f, argnums: jax.jit(jax.vmap(jax.value_and_grad(  # noqa: E731
        lambda p, o, j, a, y: mlp_mse(p, f(o, j, a), y), argnums=argnums)))(params, obs, joint, own, y)
    (got_v, got_g), (want_v, want_g) = run(windows, 0), run(concat, 0)
    pairs = list(zip(jax.tree_util.tree_leaves((got_v, got_g)), jax.tree_util.tree_leaves((want_v, want_g))))
    for a, e in pairs:
        if path == "native":
            np.testing.assert_array_equal(a, e)
        _close(a, e, 10.0)
    (_, got), (_, want) = run(windows, (0, 1, 3)), run(concat, (0, 1, 3))
    for a, e in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        _close(a, e, 10.0)
