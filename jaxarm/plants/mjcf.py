"""A :class:`~jaxarm.plants.SerialArm` as a MuJoCo model (MJCF text), for checking jaxarm against MuJoCo.

Each joint frame becomes a body nested in the previous one (``pos`` and ``xyaxes`` from
``origin_pos`` and ``origin_rot``), its joint a ``hinge`` or ``slide`` about ``axis`` with the arm's
viscous friction as ``damping`` and its ``armature``; each link's mass, centre and inertia about the
centre are its ``<inertial>``.  The arm's Coulomb friction becomes MuJoCo's ``frictionloss``, a
soft constraint with MuJoCo's default solref and solimp: jaxarm's ``fc_model="stiction"`` with its
default rate and compliance (:mod:`jaxarm.plants.stiction`) is that law, and agrees with MuJoCo to
rounding; the smoothed ``fc tanh(q'/fc_width)`` is another model of the same physics.  A payload
is a body welded to the last link at the tool frame.  MuJoCo integrates with ``RK4`` at ``timestep``;
with the torque held over each step (``qfrc_applied``) and no Coulomb friction, that is jaxarm's
rollout at ``dt = timestep`` and agrees with it to rounding.

MuJoCo is not a dependency of jaxarm: this only writes text, which ``mujoco.MjModel.from_xml_string``
reads.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from jaxarm.plants.serial import SerialArm


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(v))


def _inertial(mass, com, inertia) -> str:
    I = np.asarray(inertia, float)
    full = (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])  # MuJoCo's order: xx yy zz xy xz yz
    return f'<inertial pos="{_fmt(com)}" mass="{float(mass)!r}" fullinertia="{_fmt(full)}"/>'


def to_mjcf(arm: SerialArm, *, timestep: float = 1e-3, payload: Optional[dict] = None, frictionloss=None,
            name: Optional[str] = None, actuators: str = "") -> str:
    """MJCF text of ``arm`` (see the module docstring).

    ``payload``: ``{"mass", "com", "inertia"}`` in the tool frame (the inertia (3, 3) about its centre;
    default a point mass), a body welded to the last link; ``frictionloss``: per joint, MuJoCo's dry
    friction (default the arm's ``fc``, none where it has none); ``actuators``: an ``<actuator>`` element
    to include, its joints named as :func:`~jaxarm.plants.joint_names` names them."""
    from jaxarm.plants import stiction
    from jaxarm.plants.serial import joint_names

    if not isinstance(arm, SerialArm):
        raise TypeError(f"arm must be a jaxarm SerialArm (got {type(arm).__name__})")
    if not 0 < float(timestep) < np.inf:
        raise ValueError(f"timestep must be in (0, inf) s (got {timestep!r})")
    n = arm.n_joints
    vec = lambda v: np.broadcast_to(np.asarray(0.0 if v is None else v, float), (n,))  # noqa: E731
    fv, arma = vec(arm.fv), vec(arm.armature)
    fl = vec(arm.fc if frictionloss is None else frictionloss)
    if np.any(fv < 0) or np.any(arma < 0) or np.any(fl < 0):
        raise ValueError("fv, armature and frictionloss must be >= 0 for MuJoCo")
    if arm.fc_model == "stiction" and (float(arm.fc_rate) != stiction.RATE or arm.fc_compliance is not None):
        raise ValueError("arm: a stiction model with its own fc_rate or fc_compliance has no MuJoCo default "
                         f"frictionloss (fc_rate {stiction.RATE:.6g} /s and fc_compliance None are MuJoCo's)")
    names = joint_names(arm)
    R0, p0 = np.asarray(arm.origin_rot, float), np.asarray(arm.origin_pos, float)
    axes = np.asarray(arm.axis, float)
    opened = []
    for i in range(n):
        kind = "hinge" if arm.joints[i] == "revolute" else "slide"
        extra = f' frictionloss="{float(fl[i])!r}"' if fl[i] > 0 else ""
        opened.append(
            f'<body name="link{i + 1}" pos="{_fmt(p0[i])}" xyaxes="{_fmt(R0[i][:, 0])} {_fmt(R0[i][:, 1])}">'
            f'<joint name="{names[i]}" type="{kind}" axis="{_fmt(axes[i])}" damping="{float(fv[i])!r}" '
            f'armature="{float(arma[i])!r}"{extra}/>'
            + _inertial(np.asarray(arm.mass, float)[i], np.asarray(arm.com, float)[i],
                        np.asarray(arm.inertia, float)[i]))
    if payload is not None:
        Rt, pt = np.asarray(arm._tool_rot(), float), np.asarray(arm._tool_pos(), float)
        I = np.zeros((3, 3)) if payload.get("inertia") is None else np.asarray(payload["inertia"], float)
        opened.append(f'<body name="payload" pos="{_fmt(pt)}" xyaxes="{_fmt(Rt[:, 0])} {_fmt(Rt[:, 1])}">'
                      + _inertial(payload["mass"], payload.get("com", (0.0, 0.0, 0.0)), I))
    body = "".join(opened) + "</body>" * len(opened)
    label = (name or arm.name).replace('"', "'")
    return (f'<mujoco model="{label}"><compiler angle="radian" balanceinertia="false"/>'
            f'<option gravity="{_fmt(arm.gravity_vector)}" integrator="RK4" timestep="{float(timestep)!r}"/>'
            f"<worldbody>{body}</worldbody>{actuators}</mujoco>")
