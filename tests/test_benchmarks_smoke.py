"""The benchmarks run and return sensible numbers (no timing assertions)."""

import importlib.util
import pathlib

import numpy as np
import pytest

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



@pytest.mark.slow
def test_peers_side_by_side_without_peers(tmp_path):
    """benchmarks/peers.py in its tiny mode, with a Python that has no peers: each peer is
    reported "not installed" (no constant from elsewhere) and riskmarl's rows and ratios print."""
    import json
    import os
    import subprocess
    import sys

    bare = tmp_path / "python"  # a "peers Python" that imports nothing: the peers are not installed
    bare.write_text("#!/bin/sh\nexit 1\n")
    bare.chmod(0o755)
    out = tmp_path / "peers.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(BENCHMARKS.parent / "src"), os.environ.get("PYTHONPATH", "")]))
    env.pop("PEERS_PYTHON", None)
    r = subprocess.run([sys.executable, str(BENCHMARKS / "peers.py"), "--tiny", "--methods", "maddpg",
                        "--peers-python", str(bare), "--json", str(out)],
                       capture_output=True, text=True, timeout=300, env=env, check=True)
    text = r.stdout
    assert "machine:" in text and "AVX-512" in text
    assert "| BenchMARL MADDPG, VMAS simple_push | 1 | not installed |" in text
    assert "| riskmarl MADDPG | 1 |" in text
    results = json.loads(out.read_text())
    if results["jaxmarl"] == "not installed":  # this Python may have jaxmarl; the peers' Python has not
        assert "| not installed |" in text.split("env steps/s")[1]
    assert results["benchmarl"] == "not installed"
    (train,) = results["riskmarl_train"]
    assert train["algo"] == "maddpg" and train["frames_per_s_total"] > 0 and train["cost_over_floor"] > 0
    assert {row["n_envs"] for row in results["riskmarl_env"]} == {1}
    assert "2453" not in text and "2,453" not in text
