"""The benchmarks run and return sensible numbers (no timing assertions)."""

import importlib.util
import pathlib

import numpy as np

BENCHMARKS = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name="env_throughput"):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_benchmark_measures():
    bench = _load()
    jax_row = bench.measure_jax(1, 2, n_envs=4, steps_per_call=30, repeats=2)
    assert jax_row["steps_per_s_best"] >= jax_row["steps_per_s_median"] > 0
    assert np.isfinite(jax_row["compile_s"]) and jax_row["steps_per_call"] == 30
    mpe2_row = bench.measure_mpe2(seconds=0.2)
    assert mpe2_row["steps"] > 25 and mpe2_row["steps_per_s"] > 0  # at least one reset happened
    assert bench.machine()["jax_backend"]

