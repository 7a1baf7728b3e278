import jax
import numpy as np
import pytest

# Tests compare float32 against float64 and against finite differences, so
# 64-bit JAX is on; every Simulation still defaults to float32.
jax.config.update("jax_enable_x64", True)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
