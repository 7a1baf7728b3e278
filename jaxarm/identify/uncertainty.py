"""What an identification's result can be trusted for: the combinations of parameters the data determine, with
their standard errors (:func:`combinations`), the logs' own noise (:func:`position_noise`), and whether the
fit reached it (:func:`failure`)."""

from __future__ import annotations

from typing import Optional

import numpy as np

FAIL_RATIO = 5.0  # a fit whose residual RMS on some joint exceeds this many times the noise has failed
NOISE_FLOOR = 1e-7  # rad: the noise taken as at least this (a noiseless log still fits to rounding and model error)


def position_noise(logs) -> np.ndarray:
    """Per joint, the positions' white-noise std estimated from the logs: the third differences' robust spread
    (1.4826 x the median absolute deviation) over sqrt(20), the std of a third difference of white noise.
    A smooth motion's third difference at the sampling rate is its third derivative times T^3, far below
    any encoder's noise."""
    d = np.concatenate([np.diff(lg.q, 3, axis=0) for lg in logs])
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return 1.4826 * mad / np.sqrt(20.0)


def failure(rms, sigma_q, logs, delays) -> Optional[str]:
    """Why a fit whose residual RMS per joint is ``rms`` (rad) is no model of the arm, or None: it has failed where
    some joint's exceeds :data:`FAIL_RATIO` times the noise (``sigma_q`` where given, else
    :func:`position_noise` of the logs, at least :data:`NOISE_FLOOR`); the text names the likely causes."""
    rms = np.asarray(rms, float)
    noise = np.broadcast_to(np.maximum(float(sigma_q) if sigma_q else position_noise(logs), NOISE_FLOOR), rms.shape)
    if not np.any(rms > FAIL_RATIO * noise):
        return None
    j = int(np.argmax(rms / noise))
    return (f"the fit does not reach the noise: joint {j + 1}'s residual is {rms[j]:.3g} rad RMS, "
            f"{rms[j] / noise[j]:.3g} times the position noise {noise[j]:.3g} rad"
            + (" (given)" if sigma_q else " (estimated from the logs' third differences)")
            + f". Likely causes: units (positions not in radians, torques not in N m, or motor-side); the "
            f"delay (tried {', '.join(map(str, delays))} samples: the true one may lie outside); the arm "
            "(another model than the robot's, joints in another order or sign, a payload not declared); "
            "friction or compliance the model does not have")


COEFFICIENT_RTOL = 1e-6  # a combination's terms smaller than this (relative, in units of each parameter's scale) are dropped


def combinations(V, w, scale, names, estimate, variance, identifiable) -> list:
    """What the data determine, as combinations of the linear parameters with their standard errors.

    ``V`` (P, r), ``w`` (r,): the eigenvectors and eigenvalues of the scaled information matrix that the
    data determine; ``variance``: the residual variance in units of the residuals' (sigma^2 / sigma_q^2).
    The scaled information is R^T R with R = diag(sqrt(w)) V^T; greedy column pivoting of R (the largest
    remaining column, orthogonalised against those taken) picks r base parameters b, and each of the others
    d is R_b K's column: base combination i is beta_i = pi_b_i + sum_d K_id (scale_b_i / scale_d) pi_d, in
    pi_b_i's units (Gautier's base parameters, from the data's information instead of the regressor).  Its
    standard error is sqrt(c^T Cov c), Cov the data's covariance (the scaled pseudo-inverse on those r
    directions, no prior).  A combination of one term is an identifiable parameter of its own; one per
    base parameter is listed, those of one term included."""
    P, r = V.shape
    if r == 0:
        return []
    R = np.sqrt(w)[:, None] * V.T  # (r, P)
    Q = R.copy()
    base = []
    for _ in range(r):
        norms = np.linalg.norm(Q, axis=0)
        norms[base] = -1.0
        j = int(np.argmax(norms))
        base.append(j)
        u = Q[:, j] / norms[j]
        Q = Q - np.outer(u, u @ Q)
    rest = [j for j in range(P) if j not in base]
    K = np.linalg.solve(R[:, base], R[:, rest]) if rest else np.zeros((r, 0))  # (r, P - r)
    cov_scaled = (V / w) @ V.T * variance  # the data's covariance of pi / scale
    out = []
    for i, b in enumerate(base):
        c = np.zeros(P)
        c[b] = 1.0
        for col, d in enumerate(rest):
            if abs(K[i, col]) > COEFFICIENT_RTOL:
                c[d] = K[i, col] * scale[b] / scale[d]
        cs = c * scale  # the combination of the scaled parameters
        se = float(np.sqrt(max(cs @ cov_scaled @ cs, 0.0)))
        terms = {names[j]: float(c[j]) for j in np.flatnonzero(c)}
        text = " ".join((f"{'+' if v >= 0 else '-'} " if k else ("-" if v < 0 else "")) +
                        (f"{abs(v):.4g} " if f"{abs(v):.4g}" != "1" else "") + n  # "x", not "1 x"
                        for k, (n, v) in enumerate(sorted(terms.items(), key=lambda t: names.index(t[0]))))
        out.append({"terms": terms, "text": text, "estimate": float(c @ estimate), "stderr": se,
                    "single": len(terms) == 1 and bool(identifiable[b])})
    return out
