"""Set-point and disturbance responses of the linearised sampled loop, per joint: the overshoot and the
2 % settling time of a unit step in one joint's set point, and the peak and final deviation that a unit
step torque on one joint's input causes.

The loop is :func:`~jaxarm.analysis.sampled.broken_loop_matrix`'s (z_{k+1} = A z_k + B v_k, u_k = C z_k),
closed.  A set-point step of joint j at sample 0, the arm at rest at the old set point, is in the loop's
error coordinates the arm at rest one unit short of the new one: -1 in every block that holds joint j's
position (the arm's, each delay-line slot's, the rate filter's last position), everything else 0.  The
rate is that of the measurement, so a differenced rate gets no kick from the step (as in a rollout that
starts off its set point).  A step torque d on joint j enters with the law's own torque: z_{k+1} =
(A + B C) z_k + D d e_j from rest, D = B where the law commands the torque itself; a computed-torque law's
loop is closed at the unit-inertia outer loop, where the torque arrives as an acceleration: D = B (b^-1 M(q))^-1.  Other joints move too on a coupled arm; each joint's figures are of its
own step.  Simulated on the host with numpy over ``horizon`` seconds; not differentiable.
"""

from __future__ import annotations

import numpy as np

from jaxarm.analysis.memo import memoised
from jaxarm.analysis.sampled import position_blocks
from jaxarm.linalg import host_radius

SETTLING = 0.02  # the settling band, a share of the step
RESPONSE_KEYS = ("overshoot", "settling_time", "disturbance_peak", "disturbance_final")
HORIZON = 3.0  # s: how long the responses are simulated


def setpoint_start(n, *, delay=0, velocity="measured", integral=True) -> np.ndarray:
    """The loop state (k, n) whose column j is joint j's unit set-point step from rest: -1 in every block that
    holds joint j's position (:func:`~jaxarm.analysis.sampled.position_blocks`), 0 elsewhere."""
    held, blocks = position_blocks(delay, velocity, integral)
    start = np.zeros((blocks * n, n))
    for b in held:
        start[b * n:(b + 1) * n] -= np.eye(n)
    return start


@memoised(4)  # the responses report's and the loop picture's (a few MB each)
def step_responses(A, B, C, T, *, delay=0, velocity="measured", integral=True, horizon: float = HORIZON, D=None):
    """Per loop of the batch (A, B, C: (P, k, k), (P, k, n), (P, n, k)): the set-point step responses
    (P, N + 1, n) of each joint to its own step (error coordinates: from -1 towards 0) and the deviations
    (P, N + 1, n) each joint's unit step torque causes in it, N = horizon / T samples (q only).  ``D``
    (P, k, n): where the torque enters the loop (default ``B``)."""
    A, B, C = (np.asarray(x, np.float64) for x in (A, B, C))
    D = B if D is None else np.broadcast_to(np.asarray(D, np.float64), B.shape)
    P, k, n = B.shape
    start = setpoint_start(n, delay=delay, velocity=velocity, integral=integral)
    if start.shape[0] != k:
        raise ValueError(f"A: a state of {k} for {n} joints does not match delay={delay}, velocity={velocity!r}, "
                         f"integral={integral} ({start.shape[0]} expected)")
    closed = A + B @ C
    steps = int(np.ceil(float(horizon) / float(T)))
    z = np.broadcast_to(start, (P, k, n)).copy()  # column j: joint j's set-point step
    w = np.zeros((P, k, n))  # column j: joint j's step torque, from rest
    q_step, q_dist = [z[:, :n, :].diagonal(axis1=1, axis2=2)], [w[:, :n, :].diagonal(axis1=1, axis2=2)]
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable loop grows without bound: inf is its answer
        for _ in range(steps):
            z = closed @ z
            w = closed @ w + D
            q_step.append(z[:, :n, :].diagonal(axis1=1, axis2=2))
            q_dist.append(w[:, :n, :].diagonal(axis1=1, axis2=2))
    return np.stack(q_step, axis=1), np.stack(q_dist, axis=1)


def response_figures(A, B, C, T, *, delay=0, velocity="measured", integral=True, horizon: float = HORIZON,
                     D=None) -> dict:
    """Per loop of the batch, per joint (P, n), from :func:`step_responses`:

    overshoot           the set-point step's largest excursion beyond the new set point, a share of the step
    settling_time       s, from the step until it stays within 2 % of it (inf: not within ``horizon``)
    disturbance_peak    the largest deviation a unit step torque causes, rad (or m) per unit of input
    disturbance_final   the deviation left at the end of ``horizon`` (PD's kp^-1; PID's 0)

    A loop that is not stable gets inf in each."""
    stable = host_radius(np.asarray(A, np.float64) + np.asarray(B, np.float64) @ np.asarray(C, np.float64)) < 1
    q_step, q_dist = step_responses(A, B, C, T, delay=delay, velocity=velocity, integral=integral, horizon=horizon,
                                    D=D)
    outside = np.abs(q_step) > SETTLING
    last = q_step.shape[1] - 1 - np.argmax(outside[:, ::-1, :], axis=1)  # last sample outside the band
    settled = ~outside[:, -1, :]
    settling = np.where(outside.any(axis=1), (last + 1) * float(T), 0.0)
    settling = np.where(settled, settling, np.inf)
    bad = lambda x: np.where(stable[:, None], x, np.inf)  # noqa: E731
    return {"overshoot": bad(np.maximum(q_step.max(axis=1), 0.0)), "settling_time": bad(settling),
            "disturbance_peak": bad(np.abs(q_dist).max(axis=1)), "disturbance_final": bad(np.abs(q_dist[:, -1]))}
