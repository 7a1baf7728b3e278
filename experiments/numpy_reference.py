"""The benchmark workload in plain vectorised numpy: classical PD on the book's arm and
sinusoid, RK4 with the torque held over each step, cost = mean squared tracking error.

Independent of jaxarm (it is the yardstick the benchmark measures the JAX rollout against,
and a check of its numbers).
"""

from __future__ import annotations

import numpy as np

G = 9.8


def _accel(q1, q2, d1, d2, t1, t2):
    c2, s2 = np.cos(q2), np.sin(q2)
    c1, c12 = np.cos(q1), np.cos(q1 + q2)
    m11, m12, m22 = 3.0 + 2.0 * c2, 1.0 + c2, 1.0
    b1 = t1 + s2 * (2 * d1 * d2 + d2 * d2) - 2 * G * c1 - G * c12
    b2 = t2 - s2 * d1 * d1 - G * c12
    det = m11 * m22 - m12 * m12
    return (m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det


def pd_mse(kp, kv, steps=10_000, dt=1e-3, x0=(0.1, 0.0, 0.0, 0.0), dtype=np.float64):
    """Mean squared tracking error (summed over the two joints) of each (kp, kv) rollout."""
    kp, kv = np.asarray(kp, dtype), np.asarray(kv, dtype)
    q1, q2, d1, d2 = (np.full(kp.shape, v, dtype) for v in x0)
    acc = np.zeros(kp.shape, dtype)
    w = 2 * np.pi / 2.0
    h = dtype(dt)
    for k in range(steps):
        t = k * dt
        e1, e2 = 0.1 * np.sin(w * t) - q1, 0.1 * np.cos(w * t) - q2
        t1 = kv * (0.1 * w * np.cos(w * t) - d1) + kp * e1
        t2 = kv * (-0.1 * w * np.sin(w * t) - d2) + kp * e2
        acc += e1 * e1 + e2 * e2
        a1, a2 = _accel(q1, q2, d1, d2, t1, t2)
        k1 = (d1, d2, a1, a2)
        x = (q1, q2, d1, d2)
        s2 = [xi + h / 2 * ki for xi, ki in zip(x, k1)]
        k2 = (s2[2], s2[3], *_accel(*s2, t1, t2))
        s3 = [xi + h / 2 * ki for xi, ki in zip(x, k2)]
        k3 = (s3[2], s3[3], *_accel(*s3, t1, t2))
        s4 = [xi + h * ki for xi, ki in zip(x, k3)]
        k4 = (s4[2], s4[3], *_accel(*s4, t1, t2))
        q1, q2, d1, d2 = (xi + h / 6 * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4))
    return acc / steps
