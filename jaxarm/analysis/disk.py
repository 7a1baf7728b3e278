"""Disk margins of the sampled loop: how much gain and phase change, together, the loop survives at the
plant's input, per loop and for the coupled loop.

Gain and delay margins each vary one thing; a loop can keep both large and still be close to instability
under a small joint change of gain and phase.  The disk margin (Seiler, Packard and Gahinet, "An
introduction to disk margins", IEEE Control Systems 2020) lets every loop's gain be multiplied by any
complex factor f in the disk

    D(alpha, sigma) = {(1 + (1 - sigma) delta alpha / 2) / (1 - (1 + sigma) delta alpha / 2) : |delta| <= 1},

and is the largest alpha for which the loop stays stable:

    alpha = 1 / max_w mu(S(e^{jwT}) + (sigma - 1)/2 I),   S = (I + L)^-1,

with L the loop transfer broken at the plant's input (:func:`~jaxarm.analysis.sampled.broken_loop_matrix`)
and sigma the skew (0: balanced, gain increase and decrease alike; 1: the sensitivity S alone; -1: the
complementary sensitivity T).  Per loop ("loop at a time", the others closed) mu is |S_ii + (sigma - 1)/2|;
for the coupled loop, every joint perturbed at once and independently, mu is bounded above by
min_D sigma_max(D M D^-1) over positive diagonal D, here at the D of Osborne's balancing, so the coupled
disk margin reported is a guaranteed lower bound (exact for one joint).  From alpha, the disk's gain range
[gamma_min, gamma_max] on the real axis (a gain change alone) and its phase margin on the unit circle (a
phase change alone); every factor inside the disk, a mix of both, keeps the loop stable too.

:func:`broken_loop_margins` is evaluated on the host with numpy (complex solves on a frequency grid up to
the Nyquist frequency and the closed loop's pole angles, the worst points refined): what the reports give.
:func:`disk_peak` is the same measure in JAX, differentiable, free of LAPACK calls (the pivoted solves of
:func:`jaxarm.linalg.pivoted_solve`, the largest singular value by a trace-power bound): the form of a
disk-margin bound a gradient can follow, on a fixed grid and its refinements around the worst point.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import tied_to
from jaxarm.analysis.memo import memoised
from jaxarm.linalg import host_radius, pivoted_solve

DISK_POINTS = 400  # log-spaced frequencies from 1e-5 to 1 times the Nyquist frequency
REFINEMENTS = 3  # local grids of 16 around each worst point


def frequency_grid(T, points: int = DISK_POINTS, decades: float = 5.0) -> np.ndarray:
    """``points`` log-spaced frequencies (rad/s) from 10^-decades to 1 times the Nyquist frequency pi/T."""
    nyquist = np.pi / float(T)
    return nyquist * np.logspace(-float(decades), 0.0, int(points))


def sensitivity(A, B, C, T, omega) -> np.ndarray:
    """S(e^{jwT}) = (I + L)^-1 with L(z) = -C (zI - A)^-1 B, at each frequency of ``omega`` (rad/s);
    A (..., k, k), B (..., k, n), C (..., n, k) broadcast against omega's (..., F): (..., F, n, n)."""
    A, B, C = (np.asarray(x, np.float64) for x in (A, B, C))
    z = np.exp(1j * np.asarray(omega, np.float64) * float(T))
    k, n = B.shape[-2], B.shape[-1]
    zI = z[..., None, None] * np.eye(k)
    R = np.linalg.solve(zI - A[..., None, :, :], np.broadcast_to(B[..., None, :, :], zI.shape[:-2] + (k, n)))
    L = -(C[..., None, :, :] @ R)
    return np.linalg.inv(np.eye(n) + L)


def _osborne(M, sweeps: int = 8):
    """D M D^-1 with positive diagonal D by Osborne's balancing of |M| (rows' and columns' off-diagonal norms
    equal), batched over the leading axes; any D bounds mu above by sigma_max(D M D^-1)."""
    n = M.shape[-1]
    if n == 1:
        return M
    d = np.ones(M.shape[:-1])
    P = np.abs(M) ** 2
    off = 1.0 - np.eye(n)
    for _ in range(sweeps):
        for i in range(n):
            W = P * (d[..., :, None] / d[..., None, :]) ** 2 * off
            r, c = W[..., i, :].sum(-1), W[..., :, i].sum(-1)
            ok = (r > 0) & (c > 0)
            d[..., i] *= np.where(ok, (c / np.where(ok, r, 1.0)) ** 0.25, 1.0)
    return M * d[..., :, None] / d[..., None, :]


def _measures(S, skew):
    """Per frequency: the coupled mu bound and each loop's |M_ii|, M = S + (skew - 1)/2 I: (..., 1 + n)."""
    n = S.shape[-1]
    M = S + 0.5 * (skew - 1.0) * np.eye(n)
    coupled = np.linalg.norm(_osborne(M), ord=2, axis=(-2, -1))
    loops = np.abs(np.diagonal(M, axis1=-2, axis2=-1))
    return np.concatenate([coupled[..., None], loops], axis=-1)


def _worst(A, B, C, T, skew, grid, refinements):
    """One loop: the peak of each measure of :func:`_measures` over the frequencies and where it is, each
    worst point refined on local grids of 16 (a loop at a time keeps the memory at one grid's solves)."""
    n = B.shape[-1]
    values = _measures(sensitivity(A, B, C, T, grid), skew)  # (F, 1 + n)
    worst = np.argmax(values, axis=0)
    peak, at = values[worst, np.arange(1 + n)], grid[worst]
    i = np.clip(worst, 1, grid.size - 2) if grid.size > 2 else np.zeros_like(worst)
    span = np.maximum(grid[np.minimum(i + 1, grid.size - 1)] / grid[i],
                      grid[i] / grid[np.maximum(i - 1, 0)])  # the wider neighbour gap of each worst point
    for _ in range(refinements):
        local = np.minimum(at[:, None] * span[:, None] ** np.linspace(-1.0, 1.0, 16), grid[-1])  # (1 + n, 16)
        v = _measures(sensitivity(A, B, C, T, local), skew)  # (1 + n, 16, 1 + n): measure m on its own grid
        v = v[np.arange(1 + n), :, np.arange(1 + n)]  # (1 + n, 16)
        j = np.argmax(v, axis=-1)
        better = v[np.arange(1 + n), j]
        improve = better > peak
        peak = np.where(improve, better, peak)
        at = np.where(improve, local[np.arange(1 + n), j], at)
        span = span ** (2.0 / 15.0)
    return peak, at


def disk_range(alpha, skew=0.0):
    """The gain range (gamma_min, gamma_max) and phase margin (degrees) the disk D(alpha, skew) holds:
    its real-axis intercepts, and the largest phase phi with e^{j phi} in the disk (|phi| <= 180)."""
    alpha = np.asarray(alpha, np.float64)
    a, b = alpha * (1 - skew) / 2, alpha * (1 + skew) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.clip((1 - a) / (1 + b), 0.0, 1.0)
        hi = np.where(b < 1, (1 + a) / np.where(b < 1, 1 - b, 1.0), np.inf)
    cos = np.clip((2 - a ** 2 - b ** 2) / (2 * (1 + a * b)), -1.0, 1.0)
    return lo, hi, np.degrees(np.arccos(cos))


@memoised(16)  # the margins report's and the loop picture's
def broken_loop_margins(A, B, C, T, *, skew: float = 0.0, omega=None, points: int = DISK_POINTS,
                        refinements: int = REFINEMENTS) -> dict:
    """Disk margins of the loops (A, B, C) (:func:`~jaxarm.analysis.sampled.broken_loop_matrix`), batched
    over the leading axis of each: a dict of numpy arrays, per loop of the batch

    disk_margin             alpha of the coupled loop, every joint's input perturbed at once (a lower bound;
                            exact for one joint); 0 where the closed loop is unstable
    disk_gain_margin        gamma_max of that disk (inf beyond alpha = 2/(1 + skew))
    lower_disk_gain_margin  gamma_min of that disk
    disk_phase_margin_deg   its phase margin, degrees (a phase change alone; any mix of gain and phase
                            inside the disk holds too)
    disk_frequency          the frequency (rad/s) where the coupled margin is decided
    loop_disk_margin        (n,) each joint's alpha with the other joints closed

    ``omega`` fixes the frequencies (rad/s; no refinement), else :func:`frequency_grid` of ``points``
    frequencies and the closed loop's own (the angles of its poles over T), each worst point then refined
    ``refinements`` times on a local grid of 16."""
    A, B, C = (np.asarray(x, np.float64) for x in (A, B, C))
    closed = A + B @ C
    stable = host_radius(closed) < 1
    if omega is not None:
        grids = [np.asarray(omega, np.float64).reshape(-1)] * A.shape[0]
    else:  # the closed loop's own frequencies join the grid: a lightly damped mode's peak is never missed
        nyquist = np.pi / float(T)
        poles = np.abs(np.angle(np.linalg.eigvals(np.where(np.isfinite(closed), closed, 0.0)))) / float(T)
        grids = [np.unique(np.concatenate([frequency_grid(T, points), p[(p > 1e-5 * nyquist) & (p < nyquist)]]))
                 for p in poles]
    refine = int(refinements) if omega is None else 0
    peak, at = np.array([_worst(a, b, c, T, skew, g, refine) for a, b, c, g in zip(A, B, C, grids)]).transpose(1, 0, 2)
    with np.errstate(divide="ignore"):
        alpha = np.where(stable[:, None], 1.0 / peak, 0.0)
    lo, hi, pm = disk_range(alpha[:, 0], skew)
    return {"disk_margin": alpha[:, 0], "disk_gain_margin": np.where(stable, hi, 1.0),
            "lower_disk_gain_margin": np.where(stable, lo, 1.0), "disk_phase_margin_deg": np.where(stable, pm, 0.0),
            "disk_frequency": at[:, 0], "loop_disk_margin": alpha[:, 1:]}


# --- the same measure in JAX (differentiable, no LAPACK) -------------------------------------------------

GOAL_POINTS = 96  # the disk goal's grid: log-spaced over the 5 decades below Nyquist, 19 a decade
GOAL_REFINEMENTS = 3  # local grids of 16 around the worst point, as the host does
SINGULAR_SQUARINGS = 10  # trace-power bound of sigma_max^2: at most n^(2^-10) - 1 (0.19 % for n = 7) above it
GOAL_SWEEPS = 3  # Osborne balancing sweeps (any D gives a bound; the host balances with 8)


def _small_product(a, b):
    """a @ b for small (n, n) matrices as a broadcast product and a sum: batched over a vmap's thousands of
    frequencies, elementwise work that XLA on a CPU runs several times faster than as thousands of tiny dots."""
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def _top_singular(M, squarings: int = SINGULAR_SQUARINGS):
    """sigma_max of a complex (n, n) ``M`` from H = M^H M: log lambda_max ~ sum_k 2^-k log tr(H_k) with
    H_{k+1} = (H_k / tr H_k)^2, an upper bound within a factor n^(2^-squarings) of lambda_max, smooth."""
    H = _small_product(jnp.conj(M).T, M)
    real = jnp.real(H).dtype

    def square(k, carry):
        H, log_l = carry
        t = jnp.maximum(jnp.real(jnp.trace(H)), jnp.finfo(real).tiny)
        H = H / t
        return _small_product(H, H), log_l + jnp.log(t) * 2.0 ** (-k.astype(real))

    _, log_l = jax.lax.fori_loop(0, squarings + 1, square, tied_to((H, jnp.zeros((), real)), M))
    return jnp.exp(0.5 * log_l)


def _osborne_jax(M, sweeps: int = 8):
    """:func:`_osborne` in JAX: D M D^-1 with D from balancing |M|^2's off-diagonal rows and columns."""
    n = M.shape[-1]
    if n == 1:
        return M
    P = jax.lax.stop_gradient(jnp.abs(M) ** 2)  # D is a choice of bound: any D gives one
    off = 1.0 - jnp.eye(n, dtype=P.dtype)
    rows = jnp.arange(n)

    def balance(step, d):
        i = step % n
        W = P * (d[:, None] / d[None, :]) ** 2 * off
        ei = (rows == i).astype(P.dtype)
        r, c = ei @ W.sum(axis=1), ei @ W.sum(axis=0)
        ok = (r > 0) & (c > 0)
        return d * jnp.where(rows == i, jnp.where(ok, (c / jnp.where(ok, r, 1.0)) ** 0.25, 1.0), 1.0)

    d = jax.lax.fori_loop(0, sweeps * n, balance, tied_to(jnp.ones(n, P.dtype), P))
    return M * (d[:, None] / d[None, :]).astype(M.dtype)


def _measures_of(S, skew):
    """One frequency's coupled mu bound and each loop's |M_ii| (1 + n,), M = S + (skew - 1)/2 I."""
    M = S + 0.5 * (skew - 1.0) * jnp.eye(S.shape[-1], dtype=S.dtype)
    return jnp.concatenate([_top_singular(_osborne_jax(M, GOAL_SWEEPS))[None], jnp.abs(jnp.diagonal(M))])


def _goal_measures(A, B, C, T, omega, skew):
    """One loop (A, B, C), frequencies ``omega`` (F,): the coupled mu bound and each loop's |M_ii| (F, 1 + n),
    M = S + (skew - 1)/2 I, S = I + C (zI - A - BC)^-1 B (= (I + L)^-1, the Woodbury form)."""
    n, k = B.shape[-1], A.shape[-1]
    cdtype = jnp.result_type(A.dtype, jnp.complex64)
    closed = (A + B @ C).astype(cdtype)
    Bc, Cc = B.astype(cdtype), C.astype(cdtype)
    eye_k, eye_n = jnp.eye(k, dtype=cdtype), jnp.eye(n, dtype=cdtype)

    def at(w):
        z = jnp.exp(1j * (w * T).astype(cdtype))
        return _measures_of(eye_n + Cc @ pivoted_solve(z * eye_k - closed, Bc), skew)

    return jax.vmap(at)(omega)


def joint_factors(z, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True):
    """a(z) (n,) with L(z) = diag(a(z)) M^-1 for the undamped arm M q'' = u under zero-order hold: the loop of
    :func:`~jaxarm.analysis.sampled.broken_loop_matrix` in transfer form, each joint's law a scalar factor.

    The plant is M^-1 times the held double integrator, q = T^2 (z + 1) / (2 (z - 1)^2) M^-1 v and
    q' = T / (z - 1) M^-1 v; the law u = -z^-d [(kp + ki T/(z - 1)) q + kv r] (the integral by the rollout's
    forward Euler), r the measured rate or (1 - p)(1 - 1/z)/T / (1 - p/z) q (differenced and filtered)."""
    pq = T ** 2 * (z + 1) / (2 * (z - 1) ** 2)
    pw = T / (z - 1)
    pos = kp + ki * T / (z - 1) if integral else kp + 0 * z
    rate = pw if velocity == "measured" else (1 - rate_pole) / T * (1 - 1 / z) / (1 - rate_pole / z) * pq
    return z ** (-int(delay)) * (pos * pq + kv * rate)


def _undamped_measures(M, kp, kv, ki, T, omega, skew, loop):
    """:func:`_goal_measures` of the undamped arm's loop from its transfer form: S = (I + diag(a) M^-1)^-1 =
    M (M + diag(a))^-1, one n x n solve a frequency instead of one of the loop's whole state."""
    n = M.shape[-1]
    cdtype = jnp.result_type(M.dtype, jnp.complex64)
    Mc = M.astype(cdtype)
    eye_n = jnp.eye(n, dtype=cdtype)
    kp, kv, ki = (jnp.broadcast_to(jnp.asarray(k), (n,)).astype(cdtype) for k in (kp, kv, ki))

    def at(w):
        z = jnp.exp(1j * (w * T).astype(cdtype))
        a = joint_factors(z, kp, kv, ki, T, **loop)
        return _measures_of(Mc @ pivoted_solve(Mc + a * eye_n, eye_n), skew)

    return jax.vmap(at)(omega)


def disk_peak(A, B, C, T, *, skew: float = 0.0, points: int = GOAL_POINTS, refinements: int = GOAL_REFINEMENTS,
              omega=None):
    """The peaks over frequency of :func:`broken_loop_margins`' measures for one loop (A, B, C), in JAX:
    (1 + n,) the coupled mu bound (1 / disk_margin) and each joint's (1 / loop_disk_margin), differentiable.

    On :func:`frequency_grid` of ``points`` (or the given ``omega``, then unrefined) with the coupled
    measure's worst point refined ``refinements`` times on local grids of 16, as the host refines it, but
    without the closed loop's pole angles in the grid (they need an eigensolver).  A lightly damped mode's
    peak narrower than the grid's spacing (12.9 % at 96 points) is found by the refinement when the coarse
    grid's worst point lies on its flank (tested at zeta 0.0025: within 0.3 % of the host, the grid alone
    eleven times too high); a second narrow peak away from the worst point is not refined.  Equal to the
    host's on the same fixed grid.  Meaningful where the closed loop is stable (the
    radius constraint's concern)."""
    return _peak(lambda w, p: _goal_measures(*p, T, w, skew), (A, B, C), A.dtype, T, points, refinements, omega)


def undamped_disk_peak(M, kp, kv, ki, T, *, delay=0, velocity="measured", rate_pole=0.0, integral=True,
                       skew: float = 0.0, points: int = GOAL_POINTS, refinements: int = GOAL_REFINEMENTS, omega=None):
    """:func:`disk_peak` of the undamped arm b^-1 M(q) q'' = v (``M`` (n, n)) closed by the per-joint law, from
    the loop's transfer form (:func:`joint_factors`): the same figures (equal to rounding), with one n x n
    solve a frequency where :func:`disk_peak` solves the loop's whole state (5n for a PID law one sample
    late): the form the tuner's disk goal takes where no damping is credited."""
    loop = dict(delay=delay, velocity=velocity, rate_pole=rate_pole, integral=integral)
    return _peak(lambda w, p: _undamped_measures(*p, T, w, skew, loop), (M, kp, kv, ki), M.dtype, T, points,
                 refinements, omega)


def _peak(measures, params, dtype, T, points, refinements, omega):
    """The peaks of ``measures`` (omega (F,), params -> (F, 1 + n)) on the grid, refined around the coupled
    measure's worst point, and where each is (every measure's own frequency, over the grid and the local
    grids).  The search runs without derivatives; each peak is then evaluated again at its frequency with
    ``params`` as given, so its derivative is the measure's there (the derivative of a maximum, Danskin's):
    one frequency's tangents per measure instead of the whole grid's."""
    fixed = omega is not None
    grid = jnp.asarray(np.asarray(omega, np.float64).reshape(-1) if fixed else frequency_grid(float(T), points), dtype)
    frozen = jax.lax.stop_gradient(params)
    values = measures(grid, frozen)  # (F, 1 + n)
    best = jnp.argmax(values, axis=0)
    peak, at = jnp.max(values, axis=0), grid[best]
    if not (fixed or refinements <= 0 or grid.shape[0] < 3):
        i = jnp.clip(best[0], 1, grid.shape[0] - 2)
        span = jnp.maximum(grid[i + 1] / grid[i], grid[i] / grid[i - 1])
        top = grid[-1]
        steps = jnp.linspace(-1.0, 1.0, 16, dtype=dtype)
        cols = jnp.arange(values.shape[1])

        def refine(_, carry):
            peak, at, centre, span = carry
            local = jnp.minimum(centre * span ** steps, top)
            v = measures(local, frozen)
            j = jnp.argmax(v, axis=0)
            better = v[j, cols] > peak
            centre = jnp.where(better[0], local[j[0]], centre)  # the host's rule: move only where it improves
            return jnp.where(better, v[j, cols], peak), jnp.where(better, local[j], at), centre, span ** (2.0 / 15.0)

        peak, at, _, _ = jax.lax.fori_loop(0, int(refinements), refine, (peak, at, grid[i], span))
    return jnp.diagonal(measures(at, params))  # every measure again at its own peak's frequency
