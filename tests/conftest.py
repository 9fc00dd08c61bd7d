import os
import pathlib
import shutil
import tempfile

import jax
import pytest

DATA = pathlib.Path(__file__).resolve().parent / "data"

# The suite's programs are small and run briefly, so XLA's optimisation passes cost more than
# they save (a quarter of the suite's CPU time); results agree to rounding. For this process
# and the commands the tests start.
os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] = "1"
jax.config.update("jax_disable_most_optimizations", True)  # should a plugin have imported jax first


# Many tests train the same small programs: one persistent compilation cache for the session's
# workers and the commands they start, so each program compiles once (a cache holds compiled
# code only; results are the same). A test that sets its own cache keeps it.
_CACHE = pathlib.Path(tempfile.gettempdir()) / f"riskmarl-tests-jax-cache-{os.environ.get('PYTEST_XDIST_TESTRUNUID', os.getpid())}"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)


def pytest_sessionfinish(session):
    if not hasattr(session.config, "workerinput"):  # the controlling process, after its workers
        shutil.rmtree(_CACHE, ignore_errors=True)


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


def pytest_collection_modifyitems(items):
    """The ``slow`` tests first (their xdist groups with them): started last, one of them keeps a
    worker busy for a minute or two while the others have nothing left to run."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: otherwise as collected
