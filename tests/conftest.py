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


# The longest test files first (each file's seconds in a fresh-clone run of the whole suite on 2 cores, from
# --durations, its slowest tests only; the other files follow in their own order): pytest-xdist hands whole files
# to its two workers as each falls idle (`--dist loadfile --no-loadscope-reorder`, .ci/run), so a long file
# started last would hold one worker while the other waits, and started first is overlapped by the short ones.
LONGEST_FIRST = (
    "test_experiments_identify.py",  # 1158 s: the planar worked example 554, identify_speed 330, sysid_compare 274
    "test_worked_arm.py",  # 1139 s: the worked example on the PUMA 560
    "test_identify_arms.py",  # 740 s: the PUMA and Panda over seeds, the 7-joint fit
    "test_deployable.py",  # 492 s: the Panda's default gains
    "test_arms_tuning.py",  # 396 s: the PUMA commands
    "test_experiments.py",  # 323 s: the bench, noise_to_torque, time_to_result, the real loop
    "test_identify.py",  # 197 s
    "test_kept_programs.py",  # 135 s
    "test_distributed.py",  # 133 s
)

def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order kept
