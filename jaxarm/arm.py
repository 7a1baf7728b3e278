"""Rigid-arm dynamics: the two-link planar elbow arm and the plant interface.

The robot model of Table 3.4-1:

    M(q) q'' + V(q, q') + F_v q' + F_d(q') + G(q) + tau_d = tau
    N(q, q') = V(q, q') + F_v q' + F_d(q') + G(q)

A plant is any pytree with the methods of :class:`RigidArm`, the interface the
laws, the analysis and the rollout use and nothing else: ``n_joints``,
``mass_matrix``, ``coriolis``, ``gravity`` and ``constant_inertia`` (model
specific) and the shared ``friction``, ``viscous``, ``nonlinear`` (the bias N),
``forward_dynamics``, ``inverse_dynamics``, ``input_gain``, ``nominal_inertia``
and ``inertia_bounds`` (the shared friction reads the fields ``fv``, ``fc``,
``fc_width``, which every arm has).  :class:`jaxarm.plants.SerialArm` is the
general n-joint arm, :class:`jaxarm.motor.MotorDrivenArm` wraps any arm with
its motors.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxarm._pytree import check_finite, check_positive, check_scalar, check_shape, components, pytree_dataclass
from jaxarm.trig import cos, sin, sincos

Array = Any


def solve(M: Array, b: Array) -> Array:
    """Solve M x = b for a symmetric positive-definite M (closed form for n = 2)."""
    if M.shape == (2, 2):
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        return jnp.stack(
            [M[1, 1] * b[0] - M[0, 1] * b[1], M[0, 0] * b[1] - M[1, 0] * b[0]]
        ) / det
    return jnp.linalg.solve(M, b)


class RigidArm:
    """Methods shared by every rigid arm; subclasses give M, V and G."""

    n_joints: int

    def mass_matrix(self, q: Array) -> Array:  # pragma: no cover - interface
        raise NotImplementedError

    def coriolis(self, q: Array, qdot: Array) -> Array:  # pragma: no cover - interface
        raise NotImplementedError

    def gravity(self, q: Array) -> Array:  # pragma: no cover - interface
        raise NotImplementedError

    def friction(self, qdot: Array) -> Array:
        """F_v q' + F_d(q'), the Coulomb part smoothed as fc tanh(q'/fc_width).

        ``fc=None`` (the default) leaves the Coulomb term out of the compiled
        code altogether (it costs two tanh per RK stage); ``fc=0.0`` keeps it,
        with a traced, differentiable coefficient.
        """
        viscous = self.fv * qdot
        if self.fc is None:
            return viscous
        return viscous + self.fc * jnp.tanh(qdot / self.fc_width)

    def nonlinear(self, q: Array, qdot: Array) -> Array:
        """N(q, q') = V + F_v q' + F_d(q') + G (Table 3.4-1)."""
        return self.coriolis(q, qdot) + self.friction(qdot) + self.gravity(q)

    def constant_inertia(self) -> Array:  # pragma: no cover - interface
        """The nominal diagonal inertia of each joint (kg m^2), for the decoupled joint model (3.4-53)."""
        raise NotImplementedError

    def param_dtype(self):
        """The floating dtype of the arm's parameters."""
        return jnp.result_type(float, *[x for x in jax.tree.leaves(self) if x is not None])

    def viscous(self) -> Array:
        """F_v per joint."""
        return jnp.broadcast_to(jnp.asarray(self.fv, self.param_dtype()), (self.n_joints,))

    def input_gain(self) -> Array:
        """Generalised joint force per unit plant input (torque input: 1)."""
        return jnp.ones(self.n_joints, dtype=self.param_dtype())

    def inertia_bounds(self, qs: Array):
        """(J_low, J_high) per joint in plant-input units over configurations ``qs`` (k, n): J_low the
        smallest eigenvalue of b^-1/2 M(q) b^-1/2 over ``qs`` (the lightest mode any joint's gains meet),
        J_high each joint's largest M_ii(q)/b_i -- the range of the decoupled model (3.4-53) over a motion."""
        b = jnp.asarray(self.input_gain())
        M = jax.vmap(self.mass_matrix)(jnp.asarray(qs))
        s = 1.0 / jnp.sqrt(b)
        lam = jnp.linalg.eigvalsh(M * s[:, None] * s[None, :])
        diag = jnp.diagonal(M, axis1=-2, axis2=-1) / b
        return jnp.full(b.shape, jnp.min(lam)), jnp.max(diag, axis=0)

    def nominal_inertia(self) -> Array:
        """Constant part of diag M(q), per unit plant input: the J of (3.4-58)."""
        return self.constant_inertia() / self.input_gain()

    def forward_dynamics(self, q: Array, qdot: Array, u: Array, tau_d: Array = 0.0) -> Array:
        """q'' = M^-1 (b u - N - tau_d), b the input gain."""
        return solve(self.mass_matrix(q), self.input_gain() * u - self.nonlinear(q, qdot) - tau_d)

    def inverse_dynamics(self, q: Array, qdot: Array, qddot: Array, tau_d: Array = 0.0) -> Array:
        """The plant input u that produces q'' at (q, q')."""
        return (self.mass_matrix(q) @ qddot + self.nonlinear(q, qdot) + tau_d) / self.input_gain()


@pytree_dataclass
class TwoLinkArm(RigidArm):
    """Two-link planar elbow arm, point masses at the link ends (Example 3.2-2).

    q1 is measured from the horizontal, q2 relative to link 1, gravity along -y.
    ``fv`` and ``fc`` are per-joint viscous and Coulomb friction coefficients
    (scalars broadcast; ``fc=None``, the default, has no Coulomb term); ``fc_width`` (rad/s) is the velocity over which the
    smoothed Coulomb term reaches 76 % of ``fc``.  Defaults: the book's arm, no
    friction.
    """

    m1: float = 1.0
    m2: float = 1.0
    a1: float = 1.0
    a2: float = 1.0
    g: float = 9.8
    fv: Any = 0.0
    fc: Any = None
    fc_width: float = 0.01

    n_joints = 2

    def __post_init__(self):
        for name in ("m1", "m2", "a1", "a2", "fc_width", "g"):
            check_scalar(name, getattr(self, name))
        for name in ("m1", "m2", "a1", "a2", "fc_width"):
            check_positive(name, getattr(self, name))
        check_finite("g", self.g)
        for name in ("fv", "fc"):
            if name == "fv" or self.fc is not None:
                check_shape(name, getattr(self, name), 2)
                check_positive(name, getattr(self, name), allow_zero=True)

    def mass_matrix(self, q):
        m1, m2, a1, a2 = self.m1, self.m2, self.a1, self.a2
        c2 = cos(components(q)[1])
        m12 = m2 * a2**2 + m2 * a1 * a2 * c2
        m11 = (m1 + m2) * a1**2 + m2 * a2**2 + 2 * m2 * a1 * a2 * c2
        m22 = m2 * a2**2 * jnp.ones_like(c2)
        return jnp.stack([jnp.stack([m11, m12]), jnp.stack([m12, m22])])

    def coriolis_matrix(self, q, qdot):
        """V_m(q, q') with V = V_m q'; M' - 2 V_m is skew-symmetric (Table 2.3-1)."""
        h = self.m2 * self.a1 * self.a2 * sin(components(q)[1])
        qd1, qd2 = components(qdot)
        z = jnp.zeros_like(h)
        return jnp.stack([jnp.stack([-h * qd2, -h * (qd1 + qd2)]), jnp.stack([h * qd1, z])])

    def coriolis(self, q, qdot):
        h = self.m2 * self.a1 * self.a2 * sin(components(q)[1])
        qd1, qd2 = components(qdot)
        return jnp.stack([-h * (2 * qd1 * qd2 + qd2**2), h * qd1**2])

    def gravity(self, q):
        q1, q2 = components(q)
        c12 = cos(q1 + q2)
        return jnp.stack(
            [
                (self.m1 + self.m2) * self.g * self.a1 * cos(q1) + self.m2 * self.g * self.a2 * c12,
                self.m2 * self.g * self.a2 * c12,
            ]
        )

    def gravity_bound(self):
        """Per-joint bound g_b on |G(q)| over all q (Table 2.3-1)."""
        return jnp.stack(
            [(self.m1 + self.m2) * self.g * self.a1 + self.m2 * self.g * self.a2, self.m2 * self.g * self.a2]
        )

    def constant_inertia(self):
        """The constant portion m_ii of diag M(q): its mean over q2."""
        m1, m2, a1, a2 = self.m1, self.m2, self.a1, self.a2
        return jnp.stack([(m1 + m2) * a1**2 + m2 * a2**2, m2 * a2**2])

    def forward_dynamics(self, q, qdot, u, tau_d=0.0):
        """q'' = M^-1 (u - V - F - G - tau_d) in closed form.

        The same equations as :meth:`RigidArm.forward_dynamics`, written for
        the rollout's inner loop (this function, four times per RK4 step): one
        shared reduction per angle (:func:`jaxarm.trig.sincos`, which
        vectorises where ``jnp.sin`` does not), cos(q1 + q2) by the angle sum,
        and det M inverted once.
        """
        m1, m2, a1, a2, g = self.m1, self.m2, self.a1, self.a2, self.g
        q1, q2 = components(q)
        qd1, qd2 = components(qdot)
        u1, u2 = components(u)
        s1, c1 = sincos(q1)
        s2, c2 = sincos(q2)
        c12 = c1 * c2 - s1 * s2
        h = m2 * a1 * a2
        m22 = m2 * a2**2
        m12 = m22 + h * c2
        m11 = (m1 + m2) * a1**2 + m22 + 2 * h * c2
        f1, f2 = components(self.friction(qdot) + tau_d)
        b1 = u1 + h * s2 * (2 * qd1 * qd2 + qd2**2) - (m1 + m2) * g * a1 * c1 - m2 * g * a2 * c12 - f1
        b2 = u2 - h * s2 * qd1**2 - m2 * g * a2 * c12 - f2
        inv = 1.0 / (m11 * m22 - m12 * m12)
        return jnp.stack([(m22 * b1 - m12 * b2) * inv, (m11 * b2 - m12 * b1) * inv])

    def kinetic_energy(self, q, qdot):
        return 0.5 * qdot @ self.mass_matrix(q) @ qdot

    def potential_energy(self, q):
        y1 = self.a1 * sin(q[0])
        y2 = y1 + self.a2 * sin(q[0] + q[1])
        return self.g * (self.m1 * y1 + self.m2 * y2)
