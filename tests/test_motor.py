"""Motor-driven arm (3.4-52) and the decoupled joint model (3.4-53)."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from tests.oracle import arm_terms


def test_motor_driven_arm_matches_motor_and_link_equations(rng):
    """Solve motor (J_m th'' + B_m th' + r tau_j = k_m i, v = R i + k_b th') and link together."""
    motor = ja.Motor(Jm=(2e-4, 1e-4), Bm=(1e-3, 5e-4), km=(0.06, 0.04), kb=(0.05, 0.03), R=(1.2, 0.8), r=(0.02, 0.05))
    plant = ja.MotorDrivenArm(ja.TwoLinkArm(), motor)
    Jm, Bm, km, kb, R, r = (np.asarray(getattr(motor, k)) for k in ("Jm", "Bm", "km", "kb", "R", "r"))
    for _ in range(5):
        q, qd, v = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-10, 10, 2)
        M, V, G = arm_terms(q, qd)
        th_d = qd / r
        # unknowns (q'', tau_j): M q'' - tau_j = -V - G ; Jm q''/r + r tau_j = km (v - kb th')/R - Bm th'
        A = np.block([[M, -np.eye(2)], [np.diag(Jm / r), np.diag(r)]])
        b = np.concatenate([-V - G, km * (v - kb * th_d) / R - Bm * th_d])
        qdd_ref = np.linalg.solve(A, b)[:2]
        qdd = plant.forward_dynamics(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(v))
        np.testing.assert_allclose(qdd, qdd_ref, rtol=1e-10)


def test_decoupled_joint_model_is_3_4_52_over_km_R():
    motor = ja.Motor(Jm=2e-4, Bm=1e-3, km=0.05, kb=0.04, R=2.0, r=0.1)
    arm = ja.TwoLinkArm(fv=0.3)
    jm = ja.decoupled_joint_model(ja.MotorDrivenArm(arm, motor))
    m_ii = np.array([3.0, 1.0])  # (m1 + m2) a1^2 + m2 a2^2, m2 a2^2
    scale = 2.0 / 0.05
    np.testing.assert_allclose(jm.J, (2e-4 + 0.01 * m_ii) * scale)
    np.testing.assert_allclose(jm.B, (1e-3 + 0.04 * 0.05 / 2.0 + 0.01 * 0.3) * scale)
    np.testing.assert_allclose(jm.r, [0.1, 0.1])
    bare = ja.decoupled_joint_model(arm)
    np.testing.assert_allclose(bare.J, m_ii)
    np.testing.assert_allclose(bare.B, [0.3, 0.3])


def test_motor_validation():
    with pytest.raises(ValueError, match="r"):
        ja.Motor(r=0.0)
    with pytest.raises(ValueError, match="motor.km"):
        ja.MotorDrivenArm(ja.TwoLinkArm(), ja.Motor(km=(1.0, 2.0, 3.0)))
