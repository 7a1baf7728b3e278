"""DC motors with gears driving a rigid arm (3.4-52), and the decoupled joint model (3.4-53).

Per joint, with motor angle theta = q / r and armature voltage v as the input,

    J_m theta'' + B_m theta' + r tau_j = (k_m / R)(v - k_b theta')

(armature inductance neglected).  Substituting theta = q / r and the arm's
M(q) q'' + N = tau_j gives the plant this module simulates:

    (M(q) + J_m / r^2) q'' + N + (B_m + k_b k_m / R) / r^2 q' = k_m / (R r) v.

Its i-th row, keeping only the constant part m_ii of M and lumping the rest
into d_i, is (3.4-52): (J_m + r^2 m_ii) theta'' + (B_m + k_b k_m/R) theta' =
(k_m/R) v - r d_i; dividing by k_m/R gives (3.4-53), J theta'' + B theta' = u - r d.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import check_positive, check_shape, pytree_dataclass
from jaxarm.arm import RigidArm


@pytree_dataclass
class Motor:
    """Per-joint motor and gear constants (scalars broadcast to every joint)."""

    Jm: Any = 1e-4  # rotor inertia, kg m^2
    Bm: Any = 1e-4  # rotor damping, N m s/rad
    km: Any = 0.05  # torque constant, N m/A
    kb: Any = 0.05  # back-emf constant, V s/rad
    R: Any = 1.0  # armature resistance, ohm
    r: Any = 0.01  # gear ratio q = r theta

    def __post_init__(self):
        for name in ("Jm", "km", "kb", "R", "r"):
            check_positive(name, getattr(self, name))
        check_positive("Bm", self.Bm, allow_zero=True)

    def damping(self):
        """B_m + k_b k_m / R, the motor-side damping of (3.4-52)."""
        return self.Bm + self.kb * self.km / self.R


@pytree_dataclass
class MotorDrivenArm(RigidArm):
    """A rigid arm driven through gears by DC motors; the input is armature voltage."""

    arm: Any
    motor: Motor

    def __post_init__(self):
        if not isinstance(self.arm, RigidArm):
            raise ValueError(f"arm must be a RigidArm (got {type(self.arm).__name__})")
        for name in ("Jm", "Bm", "km", "kb", "R", "r"):
            check_shape(f"motor.{name}", getattr(self.motor, name), self.arm.n_joints)

    @property
    def n_joints(self):
        return self.arm.n_joints

    def _per_joint(self, x):
        return jnp.broadcast_to(jnp.asarray(x, dtype=self.arm.param_dtype()), (self.n_joints,))

    def mass_matrix(self, q):
        r = self._per_joint(self.motor.r)
        return self.arm.mass_matrix(q) + jnp.diag(self._per_joint(self.motor.Jm) / r**2)

    def coriolis(self, q, qdot):
        return self.arm.coriolis(q, qdot)

    def gravity(self, q):
        return self.arm.gravity(q)

    def friction(self, qdot):
        r = self._per_joint(self.motor.r)
        return self.arm.friction(qdot) + self._per_joint(self.motor.damping()) / r**2 * qdot

    def input_gain(self):
        return self._per_joint(self.motor.km / (self.motor.R * self.motor.r))

    def constant_inertia(self):
        r = self._per_joint(self.motor.r)
        return self.arm.constant_inertia() + self._per_joint(self.motor.Jm) / r**2

    def gravity_bound(self):
        return self.arm.gravity_bound()


@pytree_dataclass
class JointModel(RigidArm):
    """Decoupled linear joint model J theta'' + B theta' = u - r d (3.4-53), per joint.

    It is also a plant: ``Simulation(plant=JointModel(...))`` simulates n
    independent joints, with ``tau_d = r d`` as the disturbance, so the
    classical analysis can be checked against the same rollout as the arm.
    ``d_scale`` converts a link-side torque into the units of d (R/k_m for a
    motor, 1 for a bare arm), so the gravity bound in those units is
    ``d_scale * g_b``.
    """

    J: Any = (3.0, 1.0)
    B: Any = (0.0, 0.0)
    r: Any = (1.0, 1.0)
    d_scale: Any = (1.0, 1.0)

    def __post_init__(self):
        check_positive("J", self.J)
        check_positive("B", self.B, allow_zero=True)
        check_positive("r", self.r)

    @property
    def n_joints(self):
        return int(np.size(self.J))

    def mass_matrix(self, q):
        return jnp.diag(jnp.broadcast_to(self.J, q.shape).astype(q.dtype))

    def coriolis(self, q, qdot):
        return jnp.zeros_like(qdot)

    def gravity(self, q):
        return jnp.zeros_like(q)

    def friction(self, qdot):
        return self.B * qdot

    def input_gain(self):
        return jnp.ones(self.n_joints, dtype=jnp.result_type(self.J))

    def constant_inertia(self):
        return jnp.asarray(self.J)


def decoupled_joint_model(plant) -> JointModel:
    """The (3.4-53) model of each joint of ``plant`` (an arm or a MotorDrivenArm)."""
    if isinstance(plant, MotorDrivenArm):
        m = plant.motor
        r = plant._per_joint(m.r)
        scale = plant._per_joint(m.R / m.km)
        J = (plant._per_joint(m.Jm) + r**2 * plant.arm.constant_inertia()) * scale  # (3.4-52)/(k_m/R)
        B = plant._per_joint(m.damping()) * scale + r**2 * plant.arm.viscous() * scale
        return JointModel(J=J, B=B, r=r, d_scale=scale)
    one = jnp.ones(plant.n_joints, dtype=plant.param_dtype())
    return JointModel(J=plant.constant_inertia(), B=plant.viscous(), r=one, d_scale=one)
