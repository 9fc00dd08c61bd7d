"""The MLPs are plain ``x @ w + b`` with ReLU between, and the actor loss's own-action split of a
critic's first layer gives the whole critic's values and gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl.algos import Config, Trainer
from riskmarl.algos.networks import mlp_above, mlp_apply, mlp_init


def _numpy_mlp(layers, x):
    h = np.asarray(x, np.float64)
    for i, layer in enumerate(layers):
        h = h @ np.asarray(layer["w"], np.float64) + np.asarray(layer["b"], np.float64)
        if i < len(layers) - 1:
            h = np.maximum(h, 0.0)
    return h


def test_init_is_glorot_uniform_with_zero_biases():
    layers = mlp_init(jax.random.PRNGKey(0), (30, 64, 5), jnp.float32)
    assert [layer["w"].shape for layer in layers] == [(30, 64), (64, 5)]
    for layer, (fan_in, fan_out) in zip(layers, [(30, 64), (64, 5)]):
        limit = np.sqrt(6.0 / (fan_in + fan_out))
        assert np.abs(np.asarray(layer["w"])).max() <= limit and np.abs(np.asarray(layer["w"])).max() > 0.9 * limit
        assert not np.asarray(layer["b"]).any()


@pytest.mark.parametrize("lead", [(7,), (3, 11), ()])
def test_mlp_is_relu_layers_with_a_linear_output(lead):
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(1), 3)
    layers = mlp_init(k1, (9, 16, 16, 3), jnp.float32)
    layers = [{"w": p["w"], "b": jax.random.normal(k, p["b"].shape)} for p, k in zip(layers, jax.random.split(k2, 3))]
    x = jax.random.normal(k3, lead + (9,))
    np.testing.assert_allclose(mlp_apply(layers, x), _numpy_mlp(layers, x), rtol=1e-5, atol=1e-5)
    first = layers[0]
    np.testing.assert_array_equal(mlp_above(layers[1:], x @ first["w"] + first["b"]), mlp_apply(layers, x))


def test_a_nan_passes_through_the_relu():
    """The NaN check of a run sees a NaN that arises in a hidden layer."""
    layers = mlp_init(jax.random.PRNGKey(0), (4, 8, 1), jnp.float32)
    assert bool(jnp.isnan(mlp_apply(layers, jnp.full((2, 4), jnp.nan))).all())


@pytest.mark.parametrize("agents", [(1, 1), (2, 1)])
def test_own_action_values_are_the_critic_with_the_own_action_replaced(agents):
    """Trainer.own_action_values forms the first layer as the batch input's product plus the own
    action's change: the values and the gradient in the own action are the whole critic's on
    the input with agent i's action replaced."""
    tr = Trainer(Config(adversaries=agents[0], good=agents[1], hidden=16))
    run = tr.init(jnp.int32(0))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    states = jax.vmap(tr.env.reset_state)(jax.random.split(keys[0], 6))
    obs = jax.vmap(tr.env.observations)(states)
    A = tr.cfg.n_agents
    actions = jax.nn.softmax(jax.random.normal(keys[1], (6, A, 5)))
    own = jax.nn.softmax(jax.random.normal(keys[2], (6, A, 5)))
    x = tr.critic_input(obs, actions)

    def whole(own):
        out = []
        for i, critic in enumerate(run.critics["q"]):
            replaced = actions.at[:, i].set(own[:, i])
            out.append(mlp_apply(critic, tr.critic_input(obs, replaced))[..., 0])
        return jnp.stack(out)

    split = lambda own: tr.own_action_values(run.critics["q"], x, actions, own)  # noqa: E731
    np.testing.assert_allclose(split(own), whole(own), rtol=1e-5, atol=1e-5)
    g = jax.random.normal(keys[3], (A, 6))
    grad = lambda f: jax.grad(lambda o: jnp.sum(f(o) * g))(own)  # noqa: E731
    np.testing.assert_allclose(grad(split), grad(whole), rtol=1e-5, atol=1e-5)
