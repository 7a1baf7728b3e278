"""The fit's fast start: inverse-dynamics least squares on filtered accelerations (:func:`inverse_dynamics_guess`),
and the zero-phase rates it and the segments' start states are differenced with (:func:`zero_phase_rate`)."""

from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm.identify.logs import Log
from jaxarm.identify.model import regressor
from jaxarm.plants.serial import SerialArm


def zero_phase_rate(q, T, cutoff_hz: float = 20.0):
    """Joint rates from positions: central differences, then a forward-backward first-order low-pass
    (zero phase) at ``cutoff_hz``."""
    v = np.gradient(np.asarray(q, float), T, axis=0)
    a = np.exp(-2 * np.pi * cutoff_hz * T)
    for _ in range(2):  # forward, then backward: no phase lag
        out = np.empty_like(v)
        out[0] = v[0]
        for k in range(1, len(v)):
            out[k] = a * out[k - 1] + (1 - a) * v[k]
        v = out[::-1]
    return v


_regressor = jax.jit(regressor, static_argnums=1)
GUESS_ROWS = 20000  # rows of the inverse-dynamics regressor, at most (the logs are subsampled to it)
GUESS_CHUNK = 500  # samples per regressor call (the last padded): one compiled program whatever the logs' length


def _regressor_rows(nominal, lay, pi_nom, q, qd, qdd, loaded) -> np.ndarray:
    """The regressor Y(q, q', q'') of N samples, (N n, P) with the joint fastest, in calls of GUESS_CHUNK samples:
    the delay search's short logs and the whole logs share one program (a new length used to trace and compile
    the six-link regressor again, 14.5 s on the PUMA)."""
    N = q.shape[0]
    pad = -N % GUESS_CHUNK
    q, qd, qdd = (np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) for x in (q, qd, qdd))
    pi = jnp.asarray(pi_nom)
    Y = [np.asarray(_regressor(nominal, lay, pi, *(jnp.asarray(x[k:k + GUESS_CHUNK]) for x in (q, qd, qdd)), loaded))
         for k in range(0, N + pad, GUESS_CHUNK)]
    return np.concatenate(Y)[:N * q.shape[1]]


def inverse_dynamics_guess(logs: Sequence[Log], nominal: SerialArm, lay, delay: int, pi_nom, scale, u_max=np.inf,
                           cutoff_hz: float = 20.0, rtol: float = 1e-8,
                           carried: Optional[Sequence[bool]] = None, trim: Optional[int] = None) -> Optional[np.ndarray]:
    """Linear parameters pi from inverse-dynamics least squares, tau = Y(q, q', q'') pi: the fast initial guess.

    Rates are the logged ones or zero-phase filtered differences of the positions, accelerations the
    zero-phase filtered differences of the rates (:func:`zero_phase_rate`, ``cutoff_hz``); the samples
    the filters' start-up touches are left out, the measured positions are shifted back by ``delay``
    samples, and the torque at a sample is the mean of the two held over the intervals on either side
    of it (the central difference's span).  Commanded torques are clipped at ``u_max`` first.  Each
    joint's rows are weighted by one over its torque's spread, the columns scaled by the parameters'
    magnitudes ``scale``, and a ridge of ``rtol`` of the largest eigenvalue keeps the directions the
    data do not see at the nominal ``pi_nom``.  None where the logs are too short to leave a row per
    parameter once the filters' start-up is dropped.  ``carried``: per log, whether the layout's payload
    rode on the last link; ``trim``: leave out this many samples at each log's end (at least ``delay``), so
    that the guesses at every candidate delay take one shape, and one compiled regressor.

    The estimate is biased: the filtered accelerations lag and smooth the true ones, and on
    closed-loop data the torque is computed from the same noisy positions that enter the regressor,
    so regressor and equation error are correlated.  It is therefore a starting point only; the
    estimate is the output-error fit through the simulation, which has neither bias.
    """
    n = nominal.n_joints
    if lay.size == 0:  # nothing to fit (the delay and the segment states only)
        return np.asarray(pi_nom, float)
    rows = []
    carried = [False] * len(logs) if carried is None else list(carried)
    for lg, loaded in zip(logs, carried):
        T = lg.T
        N = lg.samples - (delay if trim is None else max(int(trim), delay))
        q = lg.q[delay:delay + N]
        qd = lg.qdot[delay:delay + N] if lg.qdot is not None else zero_phase_rate(q, T, cutoff_hz)
        qdd = zero_phase_rate(qd, T, cutoff_hz)
        tau = np.asarray(lg.tau[:N], float)
        if lg.torque == "commanded":
            lim = np.broadcast_to(np.asarray(u_max, float), (n,))
            tau = np.clip(tau, -lim, lim)
        tau = 0.5 * (tau + np.concatenate([tau[:1], tau[:-1]]))  # held over [k-1, k) and [k, k+1)
        edge = int(np.ceil(3.0 / (2 * np.pi * cutoff_hz * T)))  # three of the filter's time constants
        keep = np.arange(edge, N - edge)
        rows.append((q[keep], qd[keep], qdd[keep], tau[keep], float(loaded)))
    total = sum(r[0].shape[0] for r in rows)
    if total * n < lay.size:  # the filters' start-up takes (nearly) every sample: no guess
        return None
    stride = max(1, int(np.ceil(total * n / GUESS_ROWS)))
    Ys = []
    for r in rows:
        Ys.append(_regressor_rows(nominal, lay, pi_nom, *(x[::stride] for x in r[:3]), r[4]))  # (N n, P)
    Y = np.concatenate(Ys)
    tau = np.concatenate([r[3][::stride] for r in rows])
    w = 1.0 / np.maximum(np.std(tau, axis=0), 1e-12)  # per joint
    W = np.tile(w, tau.shape[0])
    A = Y * W[:, None] * scale[None, :]
    b = (tau.ravel() - Y @ pi_nom) * W
    H = A.T @ A
    lam = rtol * max(float(np.max(np.linalg.eigvalsh((H + H.T) / 2))), 1e-300)
    x = np.linalg.solve(H + lam * np.eye(H.shape[0]), A.T @ b)
    return np.asarray(pi_nom, float) + scale * x
