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

Evaluated on the host with numpy (complex solves on a frequency grid up to the Nyquist frequency, the
worst points refined), never inside a compiled program: not differentiable; :func:`loop_matrix`'s radius
is the form a gradient follows.
"""

from __future__ import annotations

import numpy as np

from jaxarm.linalg import host_radius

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
