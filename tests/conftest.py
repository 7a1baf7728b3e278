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

# Many tests build the same problem again (a new closure, so a new trace) and
# compile the same programs: XLA's persistent cache, in a folder of this test
# process only (never a previous run's, and never shared with the subprocesses
# some tests start), compiles each once.
_CACHE = tempfile.mkdtemp(prefix="jaxarm-test-xla-cache-")
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
# The command lines the tests run (python -m tuning.optimize, the experiments) share a cache folder
# of this test run's own, not the user's (jaxarm.cache reads JAXARM_CACHE).
_SUBPROCESS_CACHE = tempfile.mkdtemp(prefix="jaxarm-test-cli-cache-")
atexit.register(shutil.rmtree, _SUBPROCESS_CACHE, ignore_errors=True)
os.environ.setdefault("JAXARM_CACHE", _SUBPROCESS_CACHE)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
