"""Denavit-Hartenberg tables (standard and modified) to a :class:`~jaxarm.plants.serial.SerialArm`."""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from jaxarm._pytree import check_finite
from jaxarm.plants.serial import JOINT_TYPES, STANDARD_GRAVITY, SerialArm


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _compose(A, B):
    (Ra, pa), (Rb, pb) = A, B
    return Ra @ Rb, pa + Ra @ pb


def from_dh(dh: Sequence[Sequence[float]], *, convention: str = "standard", mass, com, inertia,
            joints: Optional[Sequence[str]] = None, gravity_vector=(0.0, 0.0, -STANDARD_GRAVITY),
            fv=0.0, fc=None, fc_width=0.01, armature=0.0, tool=None, name: str = "serial arm") -> SerialArm:
    """A :class:`SerialArm` from a Denavit-Hartenberg table.

    ``dh``: one row (a, alpha, d, theta) per joint, lengths in m, angles in rad; theta
    (revolute) or d (prismatic) is the joint's offset, the joint variable adds to it.
    ``convention``: "standard" (T = Rz(theta) Tz(d) Tx(a) Rx(alpha), link frame i at
    the far end of link i; Paul, Corke) or "modified" (T = Rx(alpha) Tx(a) Rz(theta)
    Tz(d), row i holding a_{i-1}, alpha_{i-1}; Craig, link frame i on joint axis i).
    ``mass`` (n,), ``com`` (n, 3) and ``inertia`` ((n, 3, 3), or (n, 6) as Ixx, Iyy,
    Izz, Ixy, Iyz, Ixz) are given in the link frames of that convention, the
    inertia about the centre of mass.  ``tool``: (R, p) of a flange frame in the
    last link frame.
    """
    dh = np.asarray(dh, float)
    if dh.ndim != 2 or dh.shape[1] != 4 or dh.shape[0] < 1:
        raise ValueError(f"dh must be a table of rows (a, alpha, d, theta), shape (n, 4) (got shape {dh.shape})")
    check_finite("dh", dh)
    n = dh.shape[0]
    if convention not in ("standard", "modified"):
        raise ValueError(f"convention must be 'standard' or 'modified' (got {convention!r})")
    joints = tuple(joints) if joints is not None else ("revolute",) * n
    if len(joints) != n or any(j not in JOINT_TYPES for j in joints):
        raise ValueError(f"joints must name {n} joints, each one of {JOINT_TYPES} (got {joints!r})")
    mass = np.asarray(mass, float)
    com = np.asarray(com, float)
    inertia = _inertia_array(inertia, n)
    if mass.shape != (n,) or com.shape != (n, 3):
        raise ValueError(f"mass must have shape ({n},) and com ({n}, 3) for a {n}-row table "
                         f"(got {mass.shape} and {com.shape})")
    origins, coms, inertias = [], [], []
    post = (np.eye(3), np.zeros(3))
    for i, (a, alpha, d, theta) in enumerate(dh):
        if convention == "standard":
            # Rz(theta) [joint] Tz(d) Tx(a) Rx(alpha); for a prismatic joint the joint is Tz(q)
            pre = (_rz(theta), np.zeros(3))
            origins.append(_compose(post, pre))
            post = (_rx(alpha), np.array([a, 0.0, d]))  # Tz(d) Tx(a) Rx(alpha) = (Rx(alpha), (a, 0, d))
        else:
            # Rx(alpha) Tx(a) Rz(theta) Tz(d) [joint]; the link frame is the joint frame
            origins.append((_rx(alpha) @ _rz(theta), np.array([a, 0.0, 0.0]) + _rx(alpha) @ np.array([0.0, 0.0, d])))
        Rb, pb = post  # link frame i in joint frame i
        coms.append(Rb @ com[i] + pb)
        inertias.append(Rb @ inertia[i] @ Rb.T)
    tool_R, tool_p = post
    if tool is not None:
        tool_R, tool_p = _compose((tool_R, tool_p), (np.asarray(tool[0], float), np.asarray(tool[1], float)))
    return SerialArm(
        origin_rot=np.stack([o[0] for o in origins]), origin_pos=np.stack([o[1] for o in origins]),
        axis=np.tile([0.0, 0.0, 1.0], (n, 1)), mass=mass, com=np.stack(coms), inertia=np.stack(inertias),
        gravity_vector=np.asarray(gravity_vector, float), fv=fv, fc=fc, fc_width=fc_width, armature=armature,
        tool_rot=tool_R, tool_pos=tool_p, joints=joints, name=name)


def _inertia_array(inertia, n):
    I = np.asarray(inertia, float)
    if I.shape == (n, 6):  # Ixx, Iyy, Izz, Ixy, Iyz, Ixz (Corke's order)
        xx, yy, zz, xy, yz, xz = I.T
        I = np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1), np.stack([xz, yz, zz], -1)], 1)
    if I.shape != (n, 3, 3):
        raise ValueError(f"inertia must have shape ({n}, 3, 3) or ({n}, 6) (got {np.shape(inertia)})")
    return I


