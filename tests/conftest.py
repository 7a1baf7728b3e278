import atexit
import os
import shutil
import tempfile

import jax
import numpy as np
import pytest

# Tests compare float32 against float64 and against finite differences, so
# 64-bit JAX is on; every Simulation still defaults to float32.
jax.config.update("jax_enable_x64", True)

def _run_folder(variable: str, prefix: str) -> str:
    """A folder of this test run's own, named by ``variable``: made by the first process (pytest,
    or pytest-xdist's controller) and removed by it at exit; the worker processes it starts
    inherit the variable and share the folder."""
    if not os.environ.get(variable):
        folder = tempfile.mkdtemp(prefix=prefix)
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        os.environ[variable] = folder
    return os.environ[variable]


# Many tests build the same problem again (a new closure, so a new trace) and
# compile the same programs: XLA's persistent cache, in a folder of this test
# run only (never a previous run's, and never shared with the subprocesses
# some tests start), compiles each once.
jax.config.update("jax_compilation_cache_dir", _run_folder("JAXARM_TEST_XLA_CACHE", "jaxarm-test-xla-cache-"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
# The command lines the tests run (python -m tuning.optimize, the experiments) share a cache folder
# of this test run's own, not the user's (jaxarm.cache reads JAXARM_CACHE; one the user set is kept).
_run_folder("JAXARM_CACHE", "jaxarm-test-cli-cache-")


@pytest.fixture(autouse=True)
def _release_programs():
    """Every compiled program stays mapped while a jit cache holds it; a whole session's would pass
    the kernel's limit on memory maps (vm.max_map_count) and XLA would crash. Past half of it,
    the in-memory caches are dropped (the persistent cache above still serves the programs)."""
    yield
    from jaxarm import cache  # imported here: after 64-bit JAX is on

    cache.release_if_crowded(0.5)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
