"""Building the native kernels: cached, and a missing compiler means XLA, not an error."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskmarl import kernels
from riskmarl.networks import dense


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    monkeypatch.setenv("RISKMARL_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv(kernels.SWITCH, "1")
    kernels.available.cache_clear()
    yield tmp_path
    kernels.available.cache_clear()


def test_without_a_compiler_layers_run_on_xla(fresh, monkeypatch):
    monkeypatch.setenv("CXX", str(fresh / "no-such-compiler"))
    with pytest.warns(UserWarning, match="native CPU kernels not built"):
        assert not kernels.available()
    x, w, b = jnp.ones((100, 64)), jnp.full((64, 64), 0.5), jnp.zeros(64)
    assert not kernels.applies(x, w, b)
    np.testing.assert_allclose(dense(x, w, b, relu_in=True), jnp.full((100, 64), 32.0))
    assert not list(fresh.iterdir()), "a failed build leaves nothing in the cache"


def test_the_build_is_cached(fresh):
    if not kernels.available():
        pytest.skip("native kernels need x86-64 with AVX-512 and a C++ compiler")
    built = sorted(fresh.iterdir())
    assert [p.suffix for p in built] == [".so"]
    kernels.available.cache_clear()
    assert kernels.available() and sorted(fresh.iterdir()) == built
    assert kernels.applies(jnp.ones((100, 64)), jnp.ones((64, 64)), jnp.ones(64))
    assert kernels.applies(jnp.ones((100, 64)), jnp.ones((64, 5)), jnp.ones(5)), "narrow layers too"
    assert not kernels.applies(jnp.ones((8, 64)), jnp.ones((64, 64)), jnp.ones(64)), "so do a few rows"
    assert jax.default_backend() == "cpu"
