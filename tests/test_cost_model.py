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
    """A riskmarl_dense_* call: act(x) @ w forward; backward x^T g (``_params``), g @ w^T
    (``_input``) or both. A riskmarl_mlp_forward call: every layer's forward product. The
    Gumbel noise kernel forms none."""
    shapes = [v.aval.shape for v in eqn.invars]
    name = eqn.params["target_name"]
    if name == "riskmarl_gumbel":
        return 0
    if name == "riskmarl_mlp_forward":
        rows = math.prod(shapes[0][:-1])
        return sum(2 * rows * w[-2] * w[-1] for w in shapes[1::2])
    product = 2 * math.prod(shapes[0]) * shapes[1][-1]
    return product if "forward" in name or name.endswith(("_params", "_input")) else 2 * product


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
