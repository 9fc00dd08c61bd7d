"""The FLOP model of an update round (Trainer.update_matmuls) is exact: it equals the FLOPs of
every product JAX traces for the update (dot_general, and the native dense kernels' calls),
loops counted as often as they run, with the native kernels on and off."""

import math

import jax
import jax.extend.core
import jax.numpy as jnp
import pytest

from riskmarl import kernels
from riskmarl.maddpg import Config, Trainer


def kernel_flops(eqn) -> int:
    """A riskmarl_dense_backward* call: x^T g (``_params``), g @ w^T (``_input``) or both. A
    riskmarl_chain_forward call (a dense layer's forward pass is a chain of one layer): every
    layer's forward product; a riskmarl_chain_backward call: every layer's weight gradient if
    it returns them, every layer's input gradient but the first's, and the first's for the
    input part whose gradient it returns (``dx_part``); a riskmarl_chain_regression call: both
    passes, with weight gradients and without dx. A chain's first operands are its input's
    parts (its ``windows`` attribute gives each one's first column and width), with the same
    rows but for the batch axes that vmap adds, on which a part may broadcast. The Gumbel
    noise kernel forms none."""
    shapes = [v.aval.shape for v in eqn.invars]
    name = eqn.params["target_name"]
    if name == "riskmarl_gumbel":
        return 0
    if name.startswith("riskmarl_chain_"):
        attributes = dict(eqn.params["attributes"])
        widths = list(attributes["windows"].val[1::2])
        parts, shapes = shapes[: len(widths)], shapes[len(widths) - 1 :]  # as if one operand held the whole input
        rows = math.prod(max(p[d] for p in parts) for d in range(len(parts[0]) - 1))  # parts broadcast under vmap
        paired = shapes[1 : 2 * ((len(shapes) - 1) // 2) + 1 : 2]  # w_1, ..., w_n of (w, b) pairs, then an addend or y
        weights = paired if "backward" not in name else shapes[1 : len(shapes) // 2 + 1]
        layers = [2 * rows * w[-2] * w[-1] for w in weights]
        if "forward" in name:
            return sum(layers)
        if "regression" in name:  # forward, weight gradients, input gradients but the first's
            return 2 * sum(layers) + sum(layers[1:])
        results = len(eqn.outvars)
        with_params, with_dx = results >= 2 * len(layers), results % 2 == 1
        dx = layers[0] * widths[attributes["dx_part"]] // sum(widths) if with_dx else 0
        return (sum(layers) if with_params else 0) + sum(layers[1:]) + dx
    product = 2 * math.prod(shapes[0]) * shapes[1][-1]
    return product if name.endswith(("_params", "_input")) else 2 * product


def traced_dot_flops(jaxpr) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            (contract, _), _ = eqn.params["dimension_numbers"]
            lhs = eqn.invars[0].aval.shape
            total += 2 * math.prod(eqn.outvars[0].aval.shape) * math.prod(lhs[i] for i in contract)
        if eqn.primitive.name == "ffi_call" and eqn.params["target_name"].startswith("riskmarl_"):
            total += kernel_flops(eqn)
        assert eqn.primitive.name not in ("while", "cond"), "trip counts unknown to this count"
        repeat = eqn.params.get("length", 1) if eqn.primitive.name == "scan" else 1
        for p in eqn.params.values():
            for sub in p if isinstance(p, (tuple, list)) else (p,):
                inner = getattr(sub, "jaxpr", sub)
                if isinstance(inner, jax.extend.core.Jaxpr):
                    total += repeat * traced_dot_flops(inner)
    return total


SMALL = dict(seeds=1, batch_size=32, hidden=16, buffer_size=200, warmup=0, start_states=8, variance_samples=3,
             rollout_states=2, rollout_samples=2)
RC = dict(algo="rc-maddpg", delta=(0.1,))


@pytest.mark.parametrize("extra", [
    {},
    {"adversaries": 2, "good": 2, "other_actions": "current"},
    {**RC, "constraint": "target"},
    {**RC, "constraint": "target", "variance_critic": "direct"},
    {**RC, "constraint": "actor", "actor_variance": "action"},
    {**RC, "constraint": "actor", "actor_variance": "state"},
    {**RC, "constraint": "actor", "actor_variance": "step", "variance_estimate": "rollout", "adversaries": 2},
])
@pytest.mark.parametrize("native", ["1", "0"])
def test_update_flops_equal_the_traced_matmuls(extra, native, monkeypatch):
    monkeypatch.setenv(kernels.SWITCH, native)
    kernels.available.cache_clear()
    assert native == "0" or kernels.available(), "the native kernels should build on this machine"
    tr = Trainer(Config(**{**SMALL, **extra}))
    run = tr.init(jnp.int32(0))
    jaxpr = jax.make_jaxpr(tr.update)(run).jaxpr
    assert tr.update_flops() == traced_dot_flops(jaxpr)
