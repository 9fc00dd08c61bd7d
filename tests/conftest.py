import os
import pathlib

import pytest

FIXTURES_DEFAULT = pathlib.Path(__file__).resolve().parent / "data" / "keepaway"


def fixture_dir() -> pathlib.Path:
    """Reference trajectories: $RISKMARL_FIXTURES, else tests/data/keepaway (see its README)."""
    return pathlib.Path(os.environ.get("RISKMARL_FIXTURES", FIXTURES_DEFAULT))


@pytest.fixture
def x64():
    """Run a test with JAX's float64 mode on, restoring the previous mode after."""
    import jax

    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)
