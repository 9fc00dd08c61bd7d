"""XLA compiler options for the training program."""

from __future__ import annotations

import functools

import jax

# XLA:CPU (jaxlib 0.10) hands dots to YNNPACK fusions by default. For this program's shapes
# (batch 1024, layers of 64 or fewer) its own dot emitter is faster with the YNNPACK fusions
# off (measured by benchmarks/speedups.py, docs/performance.md).
_CPU = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def training_compiler_options() -> dict:
    """``compiler_options`` for ``jax.jit`` of the training program: the CPU options above where
    the backend is a CPU and this jaxlib knows them, else none (GPU, older jaxlib)."""
    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(lambda x: x + 1, compiler_options=_CPU).lower(0.0).compile()
    except jax.errors.JaxRuntimeError:  # a jaxlib that predates the option
        return {}
    return dict(_CPU)
