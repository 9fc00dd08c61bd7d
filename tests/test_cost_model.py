"""The FLOP model of an update round (benchmarks/cost_model.py) is exact: it equals the FLOPs
of every product JAX traces for the update, loops counted as often as they run."""

import importlib.util
import math
import pathlib

import jax
import jax.extend.core
import jax.numpy as jnp
import pytest

from riskmarl.algos import Config, Trainer

_spec = importlib.util.spec_from_file_location(
    "cost_model", pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "cost_model.py")
cost_model = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cost_model)


def traced_dot_flops(jaxpr) -> int:
    total = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            (contract, _), _ = eqn.params["dimension_numbers"]
            lhs = eqn.invars[0].aval.shape
            total += 2 * math.prod(eqn.outvars[0].aval.shape) * math.prod(lhs[i] for i in contract)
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
RC = dict(algo="rc-maddpg", delta=(0.1,), method="literal")  # the previous defaults, overridden per case


@pytest.mark.parametrize("extra", [
    {},
    {"adversaries": 2, "good": 2},
    {**RC, "constraint": "target"},
    {**RC, "constraint": "target", "variance_critic": "direct"},
    {**RC, "constraint": "actor", "actor_variance": "action"},
    {**RC, "constraint": "actor", "actor_variance": "step", "variance_estimate": "rollout", "adversaries": 2},
    {"algo": "rc-maddpg", "delta": (0.1,)},  # the default method, choice
    {"algo": "rc-maddpg", "delta": (0.1,), "method": "step", "action_head": "gaussian", "dynamics": "mpe2"},
])
def test_update_flops_equal_the_traced_matmuls(extra):
    tr = Trainer(Config(**{**SMALL, **extra}))
    run = tr.init(jnp.int32(0))
    jaxpr = jax.make_jaxpr(tr.update)(run).jaxpr
    assert cost_model.update_flops(tr) == traced_dot_flops(jaxpr)
