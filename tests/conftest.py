import os
import pathlib

import pytest

DATA = pathlib.Path(__file__).resolve().parent / "data"


def fixture_dir(task: str = "keepaway") -> pathlib.Path:
    """A task's reference trajectories: $RISKMARL_FIXTURES for Keep-Away, $RISKMARL_FIXTURES_<TASK>
    for another (e.g. RISKMARL_FIXTURES_PREDATOR_PREY), else tests/data/<task> (see its README)."""
    folder = task.replace("-", "_")
    variable = "RISKMARL_FIXTURES" + ("" if task == "keepaway" else "_" + folder.upper())
    return pathlib.Path(os.environ.get(variable, DATA / folder))


@pytest.fixture
def x64():
    """Run a test with JAX's float64 mode on, restoring the previous mode after."""
    import jax

    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)
