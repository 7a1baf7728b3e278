"""The identified arm's parameters: physically consistent by construction, and the linear ones the data see.

Per link, the inertial parameters enter the dynamics linearly as pi = (m, m c, I_o): the mass,
its first moment and the inertia about the joint frame's origin (10 numbers).  They are
physically consistent exactly when the pseudo-inertia

    J = [[Sigma, m c], [m c^T, m]],  Sigma = tr(I_o)/2 * 1 - I_o

is positive definite, so the fit works on the log-Cholesky factor of J (J = L L^T, L lower
triangular with a positive diagonal: log of the diagonal and the six entries below it), which
every real vector maps to a consistent link.  Per joint, viscous friction fv, Coulomb friction fc
and armature (reflected motor inertia) enter linearly too and are fitted as they are.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxarm.plants.serial import SerialArm, joint_names

LINK_KEYS = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")  # pi of a link: m, m c, I_o
JOINT_KEYS = ("fv", "fc", "armature")
_TRIL = np.tril_indices(4, -1)
REGULARISE = 1e-2  # a point mass's pseudo-inertia is singular: its Sigma gets this times m (|c|^2 + 1 mm^2),
# an inertia of the order of a slender rod's, which the fit starts from and moves where the data say


class Spec(NamedTuple):
    """Which parameters are fitted: ``links`` (the inertial ones of every link), ``joints`` (a subset of
    :data:`JOINT_KEYS`, per joint)."""

    links: bool = True
    joints: tuple = JOINT_KEYS


def pseudo_inertia(m, c, I_c):
    """J of a link of mass m, centre c and inertia I_c about c (all in its joint frame)."""
    eye = jnp.eye(3, dtype=jnp.result_type(m, float))
    I_o = I_c + m * (jnp.dot(c, c) * eye - jnp.outer(c, c))
    sigma = 0.5 * jnp.trace(I_o) * eye - I_o
    h = m * c
    return jnp.block([[sigma, h[:, None]], [h[None, :], jnp.reshape(m, (1, 1))]])


def from_pseudo_inertia(J):
    """(m, c, I_c) of a pseudo-inertia."""
    m = J[3, 3]
    h = J[:3, 3]
    sigma = J[:3, :3]
    eye = jnp.eye(3, dtype=J.dtype)
    I_o = jnp.trace(sigma) * eye - sigma
    c = h / m
    return m, c, I_o - m * (jnp.dot(c, c) * eye - jnp.outer(c, c))


def linear_of_pseudo(J):
    """pi (10,) of a pseudo-inertia: m, m c, and I_o's xx, xy, xz, yy, yz, zz."""
    sigma = J[:3, :3]
    I_o = jnp.trace(sigma) * jnp.eye(3, dtype=J.dtype) - sigma
    return jnp.stack([J[3, 3], J[0, 3], J[1, 3], J[2, 3], I_o[0, 0], I_o[0, 1], I_o[0, 2], I_o[1, 1], I_o[1, 2],
                      I_o[2, 2]])


def cholesky_coordinates(J) -> np.ndarray:
    """The 10 log-Cholesky coordinates of a positive-definite J (host, numpy)."""
    L = np.linalg.cholesky(np.asarray(J, float))
    return np.concatenate([np.log(np.diag(L)), L[_TRIL]])


def pseudo_of_coordinates(theta):
    d = jnp.exp(theta[:4])
    L = jnp.diag(d).at[_TRIL].set(theta[4:])
    return L @ L.T


class Layout(NamedTuple):
    """Where each fitted parameter sits in theta, and their names."""

    spec: Spec
    n: int
    names: tuple  # of the linear parameters, in order (LINK_KEYS per link, then JOINT_KEYS per joint)

    @property
    def size(self) -> int:
        return len(self.names)


def layout(arm: SerialArm, spec: Spec = Spec()) -> Layout:
    n = arm.n_joints
    joints = joint_names(arm)
    names = []
    if spec.links:
        names += [f"link{i + 1}.{k}" for i in range(n) for k in LINK_KEYS]
    names += [f"{joints[j]}.{k}" for k in spec.joints for j in range(n)]
    return Layout(spec, n, tuple(names))


def _joint_vector(arm, key, n):
    v = getattr(arm, key)
    return np.broadcast_to(np.asarray(0.0 if v is None else v, float), (n,))


def initial_theta(arm: SerialArm, lay: Layout) -> np.ndarray:
    """theta of ``arm`` (a link without a positive-definite pseudo-inertia, a point mass, gets one by
    :data:`REGULARISE`)."""
    n = lay.n
    parts = []
    if lay.spec.links:
        for i in range(n):
            m = float(arm.mass[i])
            c = np.asarray(arm.com[i], float)
            J = np.array(pseudo_inertia(jnp.asarray(m), jnp.asarray(c), jnp.asarray(arm.inertia[i], float)))
            if m <= 0:
                J[3, 3] = 1e-3
            if np.linalg.eigvalsh(J)[0] <= 1e-9 * max(np.trace(J), 1e-12):  # a point mass: no log-Cholesky factor
                J[:3, :3] += REGULARISE * max(m, 1e-3) * (c @ c + 1e-6) * np.eye(3)
            parts.append(cholesky_coordinates(J))
    for k in lay.spec.joints:
        parts.append(_joint_vector(arm, k, n))
    return np.concatenate(parts) if parts else np.zeros(0)


def arm_of(theta, base: SerialArm, lay: Layout, nonnegative: bool = False) -> SerialArm:
    """``base`` with the fitted parameters of ``theta`` (differentiable).  ``nonnegative``: friction and
    armature below zero (an estimate within its error of zero) become zero, as a SerialArm needs."""
    n, i = lay.n, 0
    change = {}
    if lay.spec.links:
        ms, cs, Is = [], [], []
        for _ in range(n):
            m, c, I_c = from_pseudo_inertia(pseudo_of_coordinates(theta[i:i + 10]))
            ms.append(m)
            cs.append(c)
            Is.append(I_c)
            i += 10
        change.update(mass=jnp.stack(ms), com=jnp.stack(cs), inertia=jnp.stack(Is))
    for k in lay.spec.joints:
        change[k] = jnp.maximum(theta[i:i + n], 0.0) if nonnegative else theta[i:i + n]
        i += n
    return dataclasses.replace(base, **change)


def linear_of(theta, lay: Layout):
    """The linear parameters (named by ``lay.names``) of ``theta`` (differentiable)."""
    n, i, out = lay.n, 0, []
    if lay.spec.links:
        for _ in range(n):
            out.append(linear_of_pseudo(pseudo_of_coordinates(theta[i:i + 10])))
            i += 10
    out.append(theta[i:])
    return jnp.concatenate(out)
