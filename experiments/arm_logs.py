"""Logs of a true arm that differs from its nominal model, run by MuJoCo: the identification's test bench.

The true arm is the nominal one (a bundled arm or a URDF, made physical first:
:func:`jaxarm.identify.model.physical`) with every link's mass, centre and inertia changed, viscous
friction, armature and Coulomb friction it does not declare, and optionally a payload on the last
link.  MuJoCo (an independent simulator: :func:`jaxarm.plants.to_mjcf`, RK4 at the log's period,
Coulomb friction as its ``frictionloss`` constraint) runs it in closed loop: a PD law with the
arm's bias forces (computed from MuJoCo's own state) tracks a sum of sines per joint about the home
pose.  The logger reads the joints ``delay`` samples late, quantised to ``quantum`` and with
Gaussian noise, and the torques on time.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional

import numpy as np


# the poses the test and benchmark motions are centred on: tuning.arms.HOME to three digits (the measured
# numbers in the docs were taken about these)
HOME = {"puma560": (0.0, 0.785, 3.14, 0.0, 0.785, 0.0), "panda": (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)}


class Truth(NamedTuple):
    arm: object  # the true SerialArm, without the payload (its fc the MuJoCo frictionloss)
    payload: Optional[dict]  # mass, com, inertia (3, 3) about the centre, in the tool frame


def true_arm(nominal, seed: int = 0, payload_mass: float = 0.0, coulomb: float = 0.0) -> Truth:
    """The nominal arm changed: masses x U(0.8, 1.2), centres moved by up to 2 cm, inertias about the centre
    x U(0.7, 1.3) on each principal axis (kept physical), viscous friction U(0.2, 1.0) N m s/rad, armature
    U(0.01, 0.05) kg m^2 plus the nominal's, Coulomb friction ``coulomb`` x U(0.5, 1.5) N m; a payload of
    ``payload_mass`` kg 5 cm off the tool frame's origin with an inertia of its own."""
    import jax.numpy as jnp

    from jaxarm.identify.model import physical

    arm, _ = physical(nominal)
    rng = np.random.default_rng(seed)
    n = arm.n_joints
    mass = np.asarray(arm.mass, float) * rng.uniform(0.8, 1.2, n)
    com = np.asarray(arm.com, float) + rng.uniform(-0.02, 0.02, (n, 3))
    inertia = []
    for I in np.asarray(arm.inertia, float):
        sigma = 0.5 * np.trace(I) * np.eye(3) - I  # second moments: scaling them keeps the body physical
        w, V = np.linalg.eigh(sigma)
        w = np.maximum(w, 1e-3 * max(w[-1], 1e-6)) * rng.uniform(0.7, 1.3, 3)
        s = (V * w) @ V.T
        inertia.append(np.trace(s) * np.eye(3) - s)
    armature = np.broadcast_to(np.asarray(arm.armature, float), (n,)) + rng.uniform(0.01, 0.05, n)
    fc = coulomb * rng.uniform(0.5, 1.5, n) if coulomb > 0 else None
    true = dataclasses.replace(arm, mass=jnp.asarray(mass), com=jnp.asarray(com), inertia=jnp.asarray(np.stack(inertia)),
                               fv=jnp.asarray(rng.uniform(0.2, 1.0, n)), armature=jnp.asarray(armature),
                               fc=None if fc is None else jnp.asarray(fc))
    load = None
    if payload_mass > 0:
        load = {"mass": float(payload_mass), "com": [0.05, -0.03, 0.04],
                "inertia": np.diag([2e-3, 3e-3, 1.5e-3]) * payload_mass}
    return Truth(true, load)


def true_linear(arm, payload: Optional[dict] = None) -> dict:
    """The true arm's linear parameters by the names a fit with the default layout gives them (Coulomb friction 0
    where the arm has none: the fit has those terms), and a ``payload``'s (Truth.payload) as payload.m, ...,
    in the last link's joint frame."""
    import jax.numpy as jnp

    from jaxarm.identify import Spec
    from jaxarm.identify.model import initial_theta, layout

    if arm.fc is None:
        arm = dataclasses.replace(arm, fc=jnp.zeros(arm.n_joints))
    lay = layout(arm, Spec(), "linear")
    out = dict(zip(lay.names, initial_theta(arm, lay)))
    if payload is not None:
        out.update(payload_linear(arm, payload["mass"], payload["com"], payload["inertia"]))
    return out


def payload_linear(arm, mass, com, inertia) -> dict:
    """A payload of ``mass`` (kg) at ``com`` with ``inertia`` about its centre (both in the tool frame) as a fit's
    linear parameters payload.m, payload.mcx, ..., payload.Izz: in the last link's joint frame, the inertia about
    its origin."""
    from jaxarm.identify.model import LINK_KEYS, payload_in_joint_frame

    m, c, I_c = payload_in_joint_frame(arm, mass, com, inertia)
    I_o = I_c + m * (c @ c * np.eye(3) - np.outer(c, c))
    vals = [m, *(m * c), I_o[0, 0], I_o[0, 1], I_o[0, 2], I_o[1, 1], I_o[1, 2], I_o[2, 2]]
    return {f"payload.{k}": float(v) for k, v in zip(LINK_KEYS, vals)}


def reference(n: int, home, duration: float, T: float, seed: int = 0, amplitude: float = 0.5,
              base_hz: float = 0.4, harmonics: int = 4):
    """A sum of ``harmonics`` sines per joint about ``home`` (rad), frequencies base_hz x 1..harmonics with
    random phases, starting at rest on home (a raised-cosine fade over the first 0.3 s): q_d, q_d' (N, n)."""
    rng = np.random.default_rng(1000 + seed)
    t = np.arange(int(round(duration / T))) * T
    w = 2 * np.pi * base_hz * np.arange(1, harmonics + 1)
    a = amplitude * rng.uniform(0.3, 1.0, (n, harmonics)) / np.arange(1, harmonics + 1)
    ph = rng.uniform(0, 2 * np.pi, (n, harmonics))
    s = np.sum(a[None] * (np.sin(w[None, None] * t[:, None, None] + ph[None]) - np.sin(ph[None])), -1)
    sd = np.sum(a[None] * w[None, None] * np.cos(w[None, None] * t[:, None, None] + ph[None]), -1)
    fade = np.where(t < 0.3, 0.5 - 0.5 * np.cos(np.pi * t / 0.3), 1.0)[:, None]
    dfade = np.where(t < 0.3, 0.5 * np.pi / 0.3 * np.sin(np.pi * t / 0.3), 0.0)[:, None]
    return np.asarray(home, float) + fade * s, fade * sd + dfade * s


def run(truth: Truth, q_d, qd_d, T: float, carried: bool, kp=None, kv=None):
    """MuJoCo runs the true arm (with its payload where ``carried``) under PD plus its bias forces, tracking
    (q_d, q_d') from rest on q_d[0]: the true positions and the applied torques (held over each sample)."""
    import mujoco

    from jaxarm.plants import to_mjcf

    arm = truth.arm
    n = arm.n_joints
    m = mujoco.MjModel.from_xml_string(to_mjcf(arm, timestep=T, payload=truth.payload if carried else None))
    d = mujoco.MjData(m)
    d.qpos[:] = q_d[0]
    J = np.diag(np.asarray(arm.mass_matrix(np.asarray(q_d[0], float)), float))
    kp = J * 40.0 ** 2 if kp is None else np.broadcast_to(kp, (n,))  # about 40 rad/s per joint, damped
    kv = 2 * J * 40.0 if kv is None else np.broadcast_to(kv, (n,))
    N = len(q_d)
    q, tau = np.zeros((N, n)), np.zeros((N, n))
    for k in range(N):
        q[k] = d.qpos
        mujoco.mj_forward(m, d)
        tau[k] = kp * (q_d[k] - d.qpos) + kv * (qd_d[k] - d.qvel) + d.qfrc_bias
        d.qfrc_applied[:] = tau[k]
        mujoco.mj_step(m, d)
    return q, tau


def measured(q, delay: int, noise: float, quantum: float, rng):
    """What the logger reads: sample k holds the position at k - delay (the first held before), quantised to
    ``quantum`` rad (0: not) with Gaussian ``noise`` rad."""
    qm = np.concatenate([np.repeat(q[:1], delay, 0), q[:len(q) - delay]]) if delay else q.copy()
    qm = qm + noise * rng.normal(size=qm.shape)
    return np.round(qm / quantum) * quantum if quantum > 0 else qm


def write_csv(path, T, q, tau, names):
    """A log as the identification reads it: t, <joint>.position, <joint>.effort."""
    cols = ["t"] + [f"{j}.{k}" for j in names for k in ("position", "effort")]
    rows = [",".join(cols)]
    for k in range(len(q)):
        rows.append(",".join(repr(float(v)) for v in [k * T] + [x for j in range(len(names))
                                                                 for x in (q[k, j], tau[k, j])]))
    with open(path, "w") as f:
        f.write("\n".join(rows) + "\n")
    return path
