import os
import pathlib

import jax
import pytest

DATA = pathlib.Path(__file__).resolve().parent / "data"

# The suite's programs are small and run briefly, so XLA's optimisation passes cost more than
# they save (a quarter of the suite's CPU time); results agree to rounding. For this process
# and the commands the tests start.
os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
jax.config.update("jax_disable_most_optimizations", True)  # should a plugin have imported jax first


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
