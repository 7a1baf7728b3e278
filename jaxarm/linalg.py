"""Small dense linear algebra written in jnp arithmetic (no LAPACK call), and the host eigen-radius.

XLA's CPU backend runs ``jnp.linalg`` decompositions as jaxlib LAPACK custom calls, which
split a batch over XLA's intra-op thread pool and wait for it from a thread of that same pool:
a compiled program with two such calls side by side can leave every pool thread waiting for
work that no thread is left to run.  It did: the tuner's margins report of a PUMA 560 loop hung
on a 2-core machine with both pool threads in ``jax::ParallelBatchMap`` of two ``sgeev`` calls.
So the analysis builds matrices in JAX, solves the arm's small systems by the unrolled
factorisations here, and finds eigenvalues with numpy on the host (:func:`host_radius`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import tied_to


def expm(M, degree: int = 24, target: float = 2.0):
    """Matrix exponential by scaling and squaring with a Taylor polynomial, accurate for large norms.

    M / 2^s with s the smallest power that brings ||M||_inf to at most ``target``,
    the degree-``degree`` Taylor polynomial there (truncation error below 2^25/25!,
    1e-18), then s squarings: few squarings, since their rounding is what grows
    with the norm.  ``jax.scipy.linalg.expm`` loses far more on a lightly damped
    rotation of large angle (1e-6 at ||M|| ~ 1,300, against below 1e-12 here; tested
    against mpmath).
    """
    M = jnp.asarray(M)
    n = M.shape[-1]
    norm = jnp.max(jnp.sum(jnp.abs(M), -1))
    tiny = jnp.finfo(M.dtype).tiny
    s = jnp.maximum(0.0, jnp.ceil(jnp.log2(jnp.maximum(norm, tiny) / target))).astype(jnp.int32)
    X = M / 2.0 ** s.astype(M.dtype)
    eye = jnp.eye(n, dtype=M.dtype)
    E = eye
    for k in range(degree, 0, -1):  # Horner: I + X (I + X/2 (I + X/3 (...)))
        E = eye + X @ E / k
    return jax.lax.fori_loop(0, s, lambda _, E: E @ E, E)


def cholesky_solve(A, b):
    """x = A^-1 b for a symmetric positive definite (n, n) ``A`` by A = L L^T, unrolled entry by entry.

    For the small n of an arm this is a few dozen multiply-adds that vectorise over a
    batch, where a LAPACK call per matrix would not."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    inv = [None] * n
    for j in range(n):
        d = jnp.sqrt(A[j, j] - sum((L[j][k] ** 2 for k in range(j)), 0.0))
        L[j][j], inv[j] = d, 1.0 / d
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), 0.0)) * inv[j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum((L[i][k] * y[k] for k in range(i)), 0.0)) * inv[i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[k][i] * x[k] for k in range(i + 1, n)), 0.0)) * inv[i]
    return jnp.stack(x)


def lu_solve(A, b):
    """x = A^-1 b for a small (n, n) ``A`` whose leading principal minors are nonzero, unrolled.

    Doolittle elimination without pivoting: exact for a symmetric positive definite matrix
    and for one scaled by a positive diagonal (b^-1 M(q), the arm's inertia in plant-input
    units), the matrices the analysis inverts.  ``b`` is (n,) or (n, k)."""
    n = A.shape[0]
    U = [[A[i, j] for j in range(n)] for i in range(n)]
    rhs = [b[i] for i in range(n)]
    for j in range(n):
        inv = 1.0 / U[j][j]
        for i in range(j + 1, n):
            f = U[i][j] * inv
            for k in range(j + 1, n):
                U[i][k] = U[i][k] - f * U[j][k]
            rhs[i] = rhs[i] - f * rhs[j]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (rhs[i] - sum((U[i][k] * x[k] for k in range(i + 1, n)), 0.0)) / U[i][i]
    return jnp.stack(x)


def pivoted_solve(A, b):
    """x = A^-1 b for a small (k, k) ``A``, real or complex, by Gaussian elimination with partial pivoting.

    For matrices without the structure :func:`lu_solve` needs: z I - A of a loop with integrators has a
    leading entry z - 1, near 0 at low frequencies.  Elimination and back substitution are each one
    ``fori_loop`` of k whole-array steps (the pivot row found by ``argmax`` and swapped in by one-hot rows,
    no scatter), so the compiled program does not grow with k and it vectorises over a batch.  The pivot
    choice is piecewise constant: the derivative is that of the solve.  ``b`` is (k,) or (k, m)."""
    k = A.shape[-1]
    vector = b.ndim == 1
    dtype = jnp.result_type(A, b)
    M = jnp.concatenate([jnp.asarray(A, dtype), jnp.asarray(b, dtype).reshape(k, -1)], axis=1)
    rows = jnp.arange(k)

    def eliminate(j, M):
        size = jax.lax.stop_gradient(jnp.abs(M[:, j]))
        p = jnp.argmax(jnp.where(rows >= j, size, -1.0))
        ej, ep = (rows == j).astype(dtype), (rows == p).astype(dtype)
        rj, rp = ej @ M, ep @ M
        M = M + jnp.outer(ej - ep, rp - rj)  # rows j and p swapped
        pivot = rp[j]
        f = jnp.where(rows > j, M[:, j] / pivot, 0.0)
        return M - jnp.outer(f, rp)

    M = jax.lax.fori_loop(0, k, eliminate, tied_to(M, M))
    U, y = M[:, :k], M[:, k:]

    def substitute(step, x):
        i = k - 1 - step
        ei = (rows == i).astype(dtype)
        row = jnp.where(rows > i, ei @ U, 0.0)  # U[i, i+1:], the rest of the row already eliminated
        xi = (ei @ y - row @ x) / (ei @ U @ ei)
        return x + jnp.outer(ei, xi)

    x = jax.lax.fori_loop(0, k, substitute, tied_to(jnp.zeros_like(y), M))
    return x[:, 0] if vector else x


def host_radius(A) -> np.ndarray:
    """max |eig| of each matrix of the stack ``A`` (..., k, k), computed on the host by numpy.

    The margins' eigenvalues are computed here, outside XLA, not by ``jnp.linalg.eigvals``
    inside a compiled program: jaxlib's CPU LAPACK kernels split a batch over XLA's
    intra-op thread pool and wait for it from a thread of that pool, and a program that
    runs several of them side by side could wait on itself for ever (the tuner's margins
    report of a PUMA 560 loop hung so, with every thread asleep).  A matrix with a
    non-finite entry has radius inf.
    """
    A = np.asarray(A)
    if A.dtype not in (np.float32, np.float64):
        A = A.astype(np.float64)
    finite = np.all(np.isfinite(A), axis=(-2, -1))
    safe = np.where(finite[..., None, None], A, 0.0)
    rho = np.max(np.abs(np.linalg.eigvals(safe)), axis=-1) if A.shape[-1] else np.zeros(A.shape[:-2])
    return np.where(finite, rho, np.inf)


def power_radius(A, squarings: int = 24):
    """Spectral radius as lim ||A^N||^(1/N), N = 2^squarings, by normalised repeated squaring.

    Matrix products only (no eigensolver call), so it runs wherever XLA runs,
    inside sharded computations too, and is smooth to differentiate.  With
    s_k = ||A_k||_F, A_{k+1} = (A_k / s_k)^2: log rho ~ sum_k 2^-k log s_k; the
    bias is the transient factor C^(1/N) of a non-normal A (about 1e-6 relative
    for N = 2^24 and C up to 1e7, e.g. a Jordan block's N^(m-1)).
    """
    def body(k, carry):
        A, log_r = carry
        s = jnp.sqrt(jnp.sum(A * A, axis=(-2, -1)))
        s = jnp.where(s > 0, s, 1.0)
        A = A / s[..., None, None]
        return A @ A, log_r + jnp.log(s) * 2.0 ** (-k.astype(A.dtype))

    # the sum tied to A: batched (and with a tangent) wherever A is, so each vmap/jvp layer traces the loop once
    _, log_r = jax.lax.fori_loop(0, squarings + 1, body, tied_to((A, jnp.zeros(A.shape[:-2], A.dtype)), A))
    return jnp.exp(log_r)
