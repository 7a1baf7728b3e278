"""Classical margins of each joint's sampled loop, the other joints closed: gain, phase and delay margins.

The loop is the one the rollout runs, broken at the plant's input (:func:`~jaxarm.analysis.sampled.
broken_loop_matrix`: zero-order hold at the control period, the sensor's delay and rate source, the coupled
arm).  Joint i's loop "at a time" is the transfer from its plant input back to its command with every other
joint's loop closed,

    l_i(z) = 1 / S_ii(z) - 1,   S = (I + L)^-1,   L(z) = -C (zI - A)^-1 B,

the negative-feedback convention of :mod:`jaxarm.analysis.disk` (whose loop disk margins are of the same l_i).
Its margins are those a single-loop tool gives for it (python-control's ``stability_margins``, MATLAB's
``allmargin``):

- gain margins: 1/|l_i| at every phase crossover (l_i real and negative); the upper margin is the smallest
  above 1, the lower the largest below 1 (a gain *reduction* that destabilises, as a PID loop on a double
  integrator has at low frequency: the Routh bound of (3.4-62) seen from the frequency domain);
- phase margin: 180 deg + arg l_i at every gain crossover (|l_i| = 1), the smallest in magnitude;
- delay margin: the smallest pm_k / w_k over the crossovers with positive phase margin, in control samples
  (an added delay of tau multiplies l_i by exp(-j w tau); a fraction of a sample is a figure, as in
  ``allmargin``, not a realisable discrete delay).

The crossings are bracketed on a log grid up to the Nyquist frequency that holds the closed loop's own pole
frequencies, then bisected: on the host, with numpy (report figures, not a constraint).
"""

from __future__ import annotations

import numpy as np

from jaxarm.analysis.disk import frequency_grid, sensitivity
from jaxarm.analysis.memo import memoised
from jaxarm.linalg import host_radius

CLASSICAL_POINTS = 800  # log-spaced frequencies over 6 decades below Nyquist, before the closed loop's own
BISECTIONS = 60


def joint_loops(A, B, C, T, omega) -> np.ndarray:
    """l_i(e^{jwT}) = 1/S_ii - 1 of one broken loop (A, B, C) at the frequencies ``omega``: (F, n) complex."""
    S = sensitivity(A, B, C, T, omega)
    return 1.0 / np.diagonal(S, axis1=-2, axis2=-1) - 1.0


def _crossings(grid, values):
    """Brackets [a, b] of the grid where the real ``values`` (F, n) change sign: (joint, a, b) arrays."""
    s = np.sign(values)
    j, i = np.nonzero((s[:-1] * s[1:] < 0).T)
    return j, grid[i], grid[i + 1]


def _bisect(g, j, a, b, bisections=BISECTIONS):
    """Roots of g(omega)[joint j] in each bracket [a, b] (vectorised): g maps (F,) -> (F, n) real."""
    if j.size == 0:
        return a
    ga = g(a)[np.arange(j.size), j]
    for _ in range(bisections):
        m = np.sqrt(a * b)
        gm = g(m)[np.arange(j.size), j]
        left = np.sign(gm) == np.sign(ga)
        a, ga = np.where(left, m, a), np.where(left, gm, ga)
        b = np.where(left, b, m)
    return np.sqrt(a * b)


@memoised(512)  # every configuration of a few gain sets: the margins report's and the loop picture's
def joint_margins(A, B, C, T, *, points: int = CLASSICAL_POINTS) -> dict:
    """Classical margins of each joint's loop (the others closed) of one broken loop (A, B, C) at period T.

    Returns (n,) arrays: gain_margin (smallest above 1; inf: none), lower_gain_margin (largest below 1; 0:
    none), phase_margin_deg (smallest in magnitude over the gain crossovers; inf: no crossover), crossover
    (rad/s, that crossover), delay_margin (samples, smallest over the crossovers with positive phase margin;
    0 where one has a negative margin; inf: none), and the lists of every crossing (``phase_crossings``,
    ``gain_crossings``: per joint, (frequency, value) pairs).  Where the closed loop is unstable there is no
    margin: gain margins 1, phase and delay margins 0 (the crossings are still listed)."""
    A, B, C = (np.asarray(x, np.float64) for x in (A, B, C))
    T = float(T)
    n = B.shape[-1]
    nyquist = np.pi / T
    closed = A + B @ C
    poles = np.abs(np.angle(np.linalg.eigvals(closed))) / T
    grid = frequency_grid(T, points, decades=6.0)
    grid = np.unique(np.concatenate([grid, poles[(poles > grid[0]) & (poles < nyquist)]]))
    grid[-1] = nyquist * (1 - 1e-9)  # z = -1 itself can be a pole of a rate filter or a delay line
    loop = lambda w: joint_loops(A, B, C, T, w)  # noqa: E731
    l = loop(grid)  # (F, n)

    # gain crossovers: |l| = 1 (on log |l|, which bisects well over decades)
    mag = lambda w: np.log(np.abs(loop(w)))  # noqa: E731
    jg, a, b = _crossings(grid, np.log(np.abs(l)))
    wg = _bisect(mag, jg, a, b)
    lg = loop(wg)[np.arange(jg.size), jg] if jg.size else np.zeros(0, complex)
    pm = np.remainder(np.angle(lg, deg=True), 360.0) - 180.0

    # phase crossovers: Im l = 0 with Re l < 0 (python-control keeps those where the response is <= 0)
    im = lambda w: np.imag(loop(w))  # noqa: E731
    jp, a, b = _crossings(grid, np.imag(l))
    wp = _bisect(im, jp, a, b)
    lp = loop(wp)[np.arange(jp.size), jp] if jp.size else np.zeros(0, complex)
    keep = np.real(lp) < 0
    jp, wp, gm = jp[keep], wp[keep], 1.0 / np.abs(lp[keep])

    out = {k: np.empty(n) for k in ("gain_margin", "lower_gain_margin", "phase_margin_deg", "crossover",
                                    "delay_margin")}
    out["phase_crossings"], out["gain_crossings"] = [], []
    stable = host_radius(closed) < 1
    for i in range(n):
        g = gm[jp == i]
        out["gain_margin"][i] = np.min(g[g > 1], initial=np.inf)
        out["lower_gain_margin"][i] = np.max(g[g < 1], initial=0.0)
        p, w = pm[jg == i], wg[jg == i]
        if p.size:
            k = np.argmin(np.abs(p))
            out["phase_margin_deg"][i], out["crossover"][i] = p[k], w[k]
            out["delay_margin"][i] = 0.0 if np.any(p < 0) else np.min(np.radians(p) / (w * T))
        else:
            out["phase_margin_deg"][i], out["crossover"][i], out["delay_margin"][i] = np.inf, np.nan, np.inf
        if not stable:
            out["gain_margin"][i] = out["lower_gain_margin"][i] = 1.0
            out["phase_margin_deg"][i] = out["delay_margin"][i] = 0.0
        out["phase_crossings"].append(list(zip(wp[jp == i].tolist(), g.tolist())))
        out["gain_crossings"].append(list(zip(w.tolist(), p.tolist())))
    return out


def worst_joint_margins(A, B, C, T, *, points: int = CLASSICAL_POINTS) -> dict:
    """:func:`joint_margins` of a batch of broken loops (A (P, k, k), B (P, k, n), C (P, n, k)), the worst over
    the batch per joint: gain_margin (min), lower_gain_margin (max), phase_margin_deg (min), delay_margin (min,
    samples), and crossover (rad/s) and at (the batch index) where the phase margin is decided."""
    ms = [joint_margins(a, b, c, T, points=points) for a, b, c in zip(A, B, C)]
    stack = lambda k: np.stack([m[k] for m in ms])  # noqa: E731  (P, n)
    pm = stack("phase_margin_deg")
    at = np.argmin(pm, axis=0)
    n = pm.shape[1]
    return {"gain_margin": np.min(stack("gain_margin"), 0), "lower_gain_margin": np.max(stack("lower_gain_margin"), 0),
            "phase_margin_deg": pm[at, np.arange(n)], "crossover": stack("crossover")[at, np.arange(n)],
            "delay_margin": np.min(stack("delay_margin"), 0), "at": at}
