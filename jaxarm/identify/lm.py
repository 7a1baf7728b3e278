"""Levenberg-Marquardt for the identification's least squares, and its small linear-algebra helpers (the tuner's
own is tuning/lm.py: a batched, jitted one over many starts; this one runs on one problem's normal equations built
segment by segment, in numpy)."""

import numpy as np


def levenberg_marquardt(res, normal, z, iterations, log=None, tol=0.0):
    """Levenberg-Marquardt on |res(z)|^2 from ``z`` (``normal(z, r)``: the normal equations at z).  Stops when no
    step helps, when two steps in a row each lower the cost by less than 1e-9 of it or by less than ``tol``,
    or after ``iterations``.  Returns z, the cost, the iterations and whether it converged (stopped before
    ``iterations``): then z is at most one such step from where the normal equations were last built."""
    r = res(z)
    cost = float(r @ r)
    lam = 1e-3
    it, rel, small = 0, 0.0, 0
    for it in range(1, iterations + 1):
        H, g, _ = normal(z, r)
        improved = False
        for _ in range(12):
            D = np.maximum(np.diag(H), 1e-9 * np.max(np.diag(H)))  # Marquardt's scaling, floored
            step = -np.linalg.solve(H + lam * np.diag(D), g)
            z_new = z + step
            with np.errstate(over="ignore", invalid="ignore"):
                r_new = res(z_new)
                c_new = float(r_new @ r_new)
            if np.isfinite(c_new) and c_new < cost:
                z, r, improved = z_new, r_new, True
                rel = (cost - c_new) / max(c_new, 1e-300)
                cost = c_new
                lam = max(lam / 10, 1e-12)
                break
            lam *= 10
        if log:
            log(f"  iteration {it}: cost {cost:.6e}, damping {lam:.1e}")
        small = small + 1 if improved and (rel < 1e-9 or rel * cost < tol) else 0
        if not improved or small >= 2:  # no step helps, or two in a row changed the cost by < 1e-9 or tol
            return z, cost, it, True
    return z, cost, it, False


def solve_spd(C, B):
    """C^-1 B for the segment states' block of H (positive definite: each start state moves its own segment's
    positions), by Cholesky; least squares where it is not."""
    try:
        L = np.linalg.cholesky(C)
        return np.linalg.solve(L.T, np.linalg.solve(L, B))
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(C, B, rcond=None)[0]


def cost_of(res, z) -> float:
    """|res(z)|^2, inf where it is not finite."""
    with np.errstate(over="ignore", invalid="ignore"):
        r = np.asarray(res(z))
        c = float(r @ r)
    return c if np.isfinite(c) else float("inf")
