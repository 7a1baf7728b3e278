"""jaxarm.linalg: the factorisations without LAPACK, the host radius, and the margins' programs
free of LAPACK custom calls (the cause of the PUMA margins-report hang)."""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxarm import linalg

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.parametrize("n", [1, 2, 3, 6, 7])
def test_lu_and_cholesky_solve_against_numpy(n):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n))
    M = A @ A.T + 0.1 * np.eye(n)  # positive definite, not far from singular
    d = rng.uniform(0.05, 20.0, n)  # b^-1 M: rows scaled by a positive diagonal
    rhs = rng.normal(size=(n, 3))
    for mat in (M, M / d[:, None]):
        ref = np.linalg.solve(mat, rhs)
        got = np.asarray(linalg.lu_solve(jnp.asarray(mat), jnp.asarray(rhs)))
        np.testing.assert_allclose(got, ref, rtol=1e-9 * np.linalg.cond(mat), atol=1e-12)
    got = np.asarray(linalg.cholesky_solve(jnp.asarray(M), jnp.asarray(rhs)))
    np.testing.assert_allclose(got, np.linalg.solve(M, rhs), rtol=1e-9 * np.linalg.cond(M), atol=1e-12)


def test_host_radius():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 4, 4))
    A[2, 1, 1] = np.nan
    A[3, 0, 2] = np.inf
    got = linalg.host_radius(A)
    for i in (0, 1, 4):
        assert got[i] == pytest.approx(np.max(np.abs(np.linalg.eigvals(A[i]))), rel=1e-14)
    assert np.isinf(got[2]) and np.isinf(got[3])
    assert linalg.host_radius(np.zeros((3, 0, 0))).shape == (3,)
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]]) * 0.999
    assert linalg.host_radius(rot) == pytest.approx(0.999, rel=1e-14)


def test_power_radius_near_the_host_radius():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(8, 6, 6)) / 3.0
    np.testing.assert_allclose(np.asarray(linalg.power_radius(jnp.asarray(A))), linalg.host_radius(A), rtol=1e-5)


def test_margins_programs_make_no_lapack_call(tmp_path):
    """Every program the sampled-loop margins compile is free of LAPACK custom calls: two of those side
    by side in one program can wait on each other for ever (both XLA pool threads in ParallelBatchMap).
    A control program with jnp.linalg.eigvals shows the check sees such a call."""
    script = textwrap.dedent("""
        import jax, jax.numpy as jnp
        import jaxarm as ja
        from jaxarm import analysis
        sim = ja.book_simulation(ja.classical_pid, u_max=35.0, duration=0.2,
                                 sensor=ja.Sensor(delay=1, velocity="difference", rate_pole=0.5))
        gains = ja.Gains(jnp.array([2500.0, 1500.0]), jnp.array([100.0, 60.0]), jnp.array([1000.0, 500.0]))
        m = analysis.loop_margins(sim, gains, points=4, max_extra_delay=3)
        assert m["gain_margin"] > 1, m
        analysis.sampled_margins(0.17, 0.0, 2500.0, 100.0, 1000.0, 1e-3, delay=1)
        analysis.spectral_radius(0.17, 0.0, 2500.0, 100.0, 1000.0, 1e-3)
        def control_eigvals(a):
            return jnp.linalg.eigvals(a)
        jax.jit(control_eigvals)(jnp.eye(3)).block_until_ready()
        print("done")
    """)
    env = dict(os.environ, JAX_DUMP_IR_TO=str(tmp_path), JAXARM_CACHE="0")
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0 and "done" in out.stdout, out.stderr[-3000:]
    dumps = [p for p in tmp_path.iterdir() if p.is_file()]
    with_lapack = {p.name for p in dumps if "lapack" in p.read_text(errors="ignore")}
    assert any("control_eigvals" in name for name in with_lapack), sorted(p.name for p in dumps)[:20]
    assert all("control_eigvals" in name for name in with_lapack), sorted(with_lapack)


@pytest.mark.parametrize("k", [1, 2, 6, 11])
def test_pivoted_solve_against_numpy_where_the_unpivoted_one_fails(k):
    """Complex systems with a zero leading entry (no LU without pivoting exists), and z I - A of a loop with
    integrators near z = 1 (leading entry ~1e-5), as the disk goal solves them; its derivative against
    central differences."""
    import jax

    rng = np.random.default_rng(k)
    A = rng.normal(size=(k, k)) + 1j * rng.normal(size=(k, k))
    if k > 1:
        A[0, 0] = 0.0
    rhs = rng.normal(size=(k, 3)) + 1j * rng.normal(size=(k, 3))
    ref = np.linalg.solve(A, rhs)
    got = np.asarray(linalg.pivoted_solve(jnp.asarray(A), jnp.asarray(rhs)))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.linalg.cond(A) * np.abs(ref).max())
    z = np.exp(1j * 1e-5)
    loop = np.eye(k) + 1e-3 * rng.normal(size=(k, k))
    zA = z * np.eye(k) - loop
    ref = np.linalg.solve(zA, rhs)
    got = np.asarray(linalg.pivoted_solve(jnp.asarray(zA), jnp.asarray(rhs[:, 0])))
    np.testing.assert_allclose(got, ref[:, 0], rtol=0, atol=1e-13 * np.linalg.cond(zA) * np.abs(ref).max())
    E = rng.normal(size=(k, k))
    f = lambda s: jnp.real(linalg.pivoted_solve(jnp.asarray(A) + s * E, jnp.asarray(rhs))).sum()  # noqa: E731
    h = 1e-6
    assert float(jax.grad(f)(0.0)) == pytest.approx((float(f(h)) - float(f(-h))) / (2 * h), rel=1e-6, abs=1e-9)
