"""jaxarm.trig.sincos against numpy's sin/cos in extended precision."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxarm.trig import cos, sin, sincos


def _reference(x):
    xl = np.asarray(x, np.float64).astype(np.longdouble)
    return np.sin(xl), np.cos(xl)


@pytest.mark.parametrize(
    "dtype, limit, ulps",
    [(np.float32, 8192.0, 1.0), (np.float64, 1e4, 1.0)],
)
def test_accuracy_over_the_range(dtype, limit, ulps):
    # a dense grid over the arm's range and a sparser one out to the stated limit
    x = np.concatenate([np.linspace(-8, 8, 400_001), np.linspace(-limit, limit, 400_001)]).astype(dtype)
    s, c = (np.asarray(v) for v in sincos(jnp.asarray(x)))
    assert s.dtype == dtype and c.dtype == dtype
    rs, rc = _reference(x)
    eps = np.finfo(dtype).eps
    # absolute error within `ulps` machine epsilons of the exact value (|sin|, |cos| <= 1)
    assert np.max(np.abs(s - rs)) <= ulps * eps
    assert np.max(np.abs(c - rc)) <= ulps * eps
    # and relative accuracy where sin is small (x near 0)
    small = (np.abs(x) > 1e-30) & (np.abs(x) < 0.5)
    assert np.max(np.abs(s[small] - rs[small]) / np.abs(rs[small])) <= 2 * eps


def test_quadrant_boundaries_and_symmetry():
    k = np.arange(-40, 41)
    x = jnp.asarray(k * np.pi / 4, jnp.float64)
    s, c = sincos(x)
    rs, rc = _reference(np.asarray(x))
    np.testing.assert_allclose(s, rs, rtol=0, atol=4e-16)
    np.testing.assert_allclose(c, rc, rtol=0, atol=4e-16)
    y = jnp.linspace(-20, 20, 1001)
    np.testing.assert_array_equal(sin(-y), -sin(y))
    np.testing.assert_array_equal(cos(-y), cos(y))
    np.testing.assert_allclose(sin(y) ** 2 + cos(y) ** 2, 1.0, rtol=0, atol=4e-16)


def test_derivatives_are_exact_cos_and_minus_sin():
    x = jnp.linspace(-7.0, 7.0, 301)
    s, c = sincos(x)
    ds = jax.vmap(jax.grad(sin))(x)
    dc = jax.vmap(jax.grad(cos))(x)
    np.testing.assert_array_equal(ds, c)
    np.testing.assert_array_equal(dc, -s)
    _, tangent = jax.jvp(sincos, (x,), (2 * jnp.ones_like(x),))
    np.testing.assert_array_equal(tangent[0], 2 * c)
    # second derivative through the custom rule
    np.testing.assert_allclose(jax.vmap(jax.grad(jax.grad(sin)))(x), -s, rtol=0, atol=1e-15)


def test_special_values_and_dtypes():
    s, c = sincos(jnp.asarray([np.inf, -np.inf, np.nan, 0.0, -0.0], jnp.float32))
    assert np.all(np.isnan(np.asarray(s[:3]))) and np.all(np.isnan(np.asarray(c[:3])))
    assert float(s[3]) == 0.0 and float(c[3]) == 1.0
    h, hc = sincos(jnp.asarray([0.5, 2.0], jnp.bfloat16))
    assert h.dtype == jnp.bfloat16 and hc.dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(h, np.float32), np.sin([0.5, 2.0]), rtol=1e-2)
    si, ci = sincos(jnp.asarray([0, 1, 2]))  # integers are promoted to the default float
    assert jnp.issubdtype(si.dtype, jnp.floating)
    np.testing.assert_allclose(ci, np.cos([0, 1, 2]), rtol=1e-15)


def test_mode_is_arithmetic_on_the_cpu_and_native_by_choice(monkeypatch):
    from jaxarm import trig
    x = jnp.linspace(-20.0, 20.0, 101, dtype=jnp.float32)
    monkeypatch.delenv("JAXARM_TRIG", raising=False)
    assert trig.mode() == "arithmetic"  # the CPU backend
    monkeypatch.setenv("JAXARM_TRIG", "native")
    s, c = sincos(x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
    _, tangent = jax.jvp(sincos, (x,), (jnp.ones_like(x),))
    np.testing.assert_allclose(np.asarray(tangent[0]), np.cos(np.asarray(x)), atol=2e-6)
    monkeypatch.setenv("JAXARM_TRIG", "fast")
    with pytest.raises(ValueError, match="JAXARM_TRIG must be one of"):
        sincos(x)
