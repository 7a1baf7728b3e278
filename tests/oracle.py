"""An independent, slow numpy implementation of the same simulation.

Written from the book's equations (Example 3.2-2 arm, Table 3.4-1 laws,
fixed-step RK4 with the control held over each step) without importing
jaxarm, so that a wrong sign or a missing term in either shows up as a
disagreement.
"""

import numpy as np


def arm_terms(q, qd, m1=1.0, m2=1.0, a1=1.0, a2=1.0, g=9.8):
    c1, c2, s2 = np.cos(q[0]), np.cos(q[1]), np.sin(q[1])
    c12 = np.cos(q[0] + q[1])
    M = np.array(
        [
            [(m1 + m2) * a1**2 + m2 * a2**2 + 2 * m2 * a1 * a2 * c2, m2 * a2**2 + m2 * a1 * a2 * c2],
            [m2 * a2**2 + m2 * a1 * a2 * c2, m2 * a2**2],
        ]
    )
    V = np.array([-m2 * a1 * a2 * (2 * qd[0] * qd[1] + qd[1] ** 2) * s2, m2 * a1 * a2 * qd[0] ** 2 * s2])
    G = np.array([(m1 + m2) * g * a1 * c1 + m2 * g * a2 * c12, m2 * g * a2 * c12])
    return M, V, G


def simulate(law, kp, kv, ki=0.0, x0=(0.1, 0, 0, 0), dt=1e-3, steps=1000, u_max=np.inf, tau_d=0.0):
    """Book sinusoid; law in {'pd', 'pid', 'pd_gravity', 'ct'}; returns (q, u_cmd, u_app) per step."""
    x = np.array(x0, float)
    eps = np.zeros(2)
    w = 2 * np.pi / 2.0

    def desired(t):
        qd = np.array([0.1 * np.sin(w * t), 0.1 * np.cos(w * t)])
        qdd = np.array([0.1 * w * np.cos(w * t), -0.1 * w * np.sin(w * t)])
        qddd = -(w**2) * qd
        return qd, qdd, qddd

    def f(x, tau):
        M, V, G = arm_terms(x[:2], x[2:])
        return np.concatenate([x[2:], np.linalg.solve(M, tau - V - G - tau_d)])

    qs, ucs, uas = [], [], []
    for k in range(steps):
        t = k * dt
        qd, qdd, qddd = desired(t)
        e, ed = qd - x[:2], qdd - x[2:]
        if law == "pd":
            u = kv * ed + kp * e
        elif law == "pid":
            u = kv * ed + kp * e + ki * eps
        elif law == "pd_gravity":
            u = kv * ed + kp * e + arm_terms(x[:2], x[2:])[2]
        elif law == "ct":
            M, V, G = arm_terms(x[:2], x[2:])
            u = M @ (qddd + kv * ed + kp * e) + V + G
        else:
            raise ValueError(law)
        ua = np.clip(u, -u_max, u_max)
        qs.append(x[:2].copy())
        ucs.append(u)
        uas.append(ua)
        eps = eps + dt * e
        k1 = f(x, ua)
        k2 = f(x + dt / 2 * k1, ua)
        k3 = f(x + dt / 2 * k2, ua)
        k4 = f(x + dt * k3, ua)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(qs), np.array(ucs), np.array(uas), x
