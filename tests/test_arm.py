"""Arm dynamics checked against physics: energies, Lagrange's equations, properties."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from jaxarm.arm import solve
from jaxarm.integrate import rk4_step


def random_arm(rng):
    m1, m2, a1, a2 = rng.uniform(0.3, 3.0, 4)
    return ja.TwoLinkArm(m1=m1, m2=m2, a1=a1, a2=a2, g=9.81)


def lagrangian(arm, q, qd):
    """Point masses at the link ends, written from the geometry, not from M."""
    p1 = arm.a1 * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])])
    p2 = p1 + arm.a2 * jnp.array([jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])])
    v1 = jax.jvp(lambda q: arm.a1 * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])]), (q,), (qd,))[1]
    v2 = jax.jvp(
        lambda q: arm.a1 * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])])
        + arm.a2 * jnp.array([jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])]),
        (q,),
        (qd,),
    )[1]
    T = 0.5 * arm.m1 * v1 @ v1 + 0.5 * arm.m2 * v2 @ v2
    P = arm.g * (arm.m1 * p1[1] + arm.m2 * p2[1])
    return T - P


def test_mass_matrix_symmetric_positive_definite(rng):
    for _ in range(20):
        arm = random_arm(rng)
        M = np.asarray(arm.mass_matrix(jnp.asarray(rng.uniform(-np.pi, np.pi, 2))))
        np.testing.assert_allclose(M, M.T, atol=0)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_dynamics_follow_from_lagrangian(rng):
    """tau = d/dt dL/dqd - dL/dq equals M qdd + V + G, for random arms and states."""
    for _ in range(10):
        arm = random_arm(rng)
        q, qd, qdd = (jnp.asarray(rng.uniform(-2, 2, 2)) for _ in range(3))
        dL_dqd = jax.grad(lagrangian, argnums=2)
        # d/dt of dL/dqd along (qd, qdd)
        ddt = jax.jvp(lambda q, qd: dL_dqd(arm, q, qd), (q, qd), (qd, qdd))[1]
        tau_lagrange = ddt - jax.grad(lagrangian, argnums=1)(arm, q, qd)
        tau_model = arm.mass_matrix(q) @ qdd + arm.coriolis(q, qd) + arm.gravity(q)
        np.testing.assert_allclose(tau_model, tau_lagrange, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(arm.gravity(q), jax.grad(arm.potential_energy)(q), rtol=1e-12)


def test_coriolis_matrix_and_skew_symmetry(rng):
    """V = V_m qd, and Mdot - 2 V_m is skew-symmetric (Table 2.3-1)."""
    for _ in range(10):
        arm = random_arm(rng)
        q, qd = jnp.asarray(rng.uniform(-2, 2, 2)), jnp.asarray(rng.uniform(-3, 3, 2))
        Vm = arm.coriolis_matrix(q, qd)
        np.testing.assert_allclose(Vm @ qd, arm.coriolis(q, qd), rtol=1e-12, atol=1e-12)
        Mdot = jax.jvp(arm.mass_matrix, (q,), (qd,))[1]
        S = np.asarray(Mdot - 2 * Vm)
        np.testing.assert_allclose(S, -S.T, atol=1e-12)
        x = rng.normal(size=2)
        assert abs(x @ S @ x) < 1e-12


def test_energy_conserved_without_input_or_friction():
    arm = ja.TwoLinkArm()
    dt, steps = 1e-3, 10_000

    def f(t, x):
        return x[1], arm.forward_dynamics(x[0], x[1], jnp.zeros(2))

    def energy(x):
        return arm.kinetic_energy(*x) + arm.potential_energy(x[0])

    x0 = (jnp.array([0.3, -0.7]), jnp.array([1.0, -0.5]))
    xs = jax.lax.scan(lambda x, k: (rk4_step(f, k * dt, x, dt),) * 2, x0, jnp.arange(steps))[1]
    E = jax.vmap(lambda q, qd: energy((q, qd)))(*xs)
    E0 = energy(x0)
    drift = float(jnp.max(jnp.abs(E - E0)) / abs(E0))
    assert drift < 1e-8, drift


def test_friction_dissipates_energy():
    arm = ja.TwoLinkArm(fv=0.5, fc=0.2, g=0.0)
    qd = jnp.array([1.0, -2.0])
    power = qd @ (-arm.friction(qd))
    assert power < 0
    np.testing.assert_allclose(arm.friction(-qd), -arm.friction(qd))
    assert np.isfinite(jax.grad(lambda v: arm.friction(v).sum())(jnp.zeros(2))).all()


def test_forward_inverse_round_trip(rng):
    arms = [ja.TwoLinkArm(fv=(0.3, 0.1), fc=0.2), ja.MotorDrivenArm(ja.TwoLinkArm(), ja.Motor())]
    for arm in arms:
        for _ in range(10):
            q, qd, u = (jnp.asarray(rng.uniform(-2, 2, 2)) for _ in range(3))
            tau_d = jnp.asarray(rng.uniform(-1, 1, 2))
            qdd = arm.forward_dynamics(q, qd, u, tau_d)
            np.testing.assert_allclose(arm.inverse_dynamics(q, qd, qdd, tau_d), u, rtol=1e-10, atol=1e-10)


def test_closed_form_solve_matches_linalg(rng):
    A = rng.normal(size=(2, 2))
    M = jnp.asarray(A @ A.T + np.eye(2))
    b = jnp.asarray(rng.normal(size=2))
    np.testing.assert_allclose(solve(M, b), np.linalg.solve(M, b), rtol=1e-12)


def test_gravity_bound_holds(rng):
    arm = ja.TwoLinkArm()
    qs = jnp.asarray(rng.uniform(-np.pi, np.pi, (2000, 2)))
    G = jax.vmap(arm.gravity)(qs)
    gb = arm.gravity_bound()
    assert np.all(np.abs(G) <= gb + 1e-12)
    np.testing.assert_allclose(gb, [29.4, 9.8])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(m1=0.0), "m1"),
        (dict(a2=-1.0), "a2"),
        (dict(g=float("nan")), "g"),
        (dict(fv=(1.0, 2.0, 3.0)), "fv"),
        (dict(fc=-0.1), "fc"),
    ],
)
def test_bad_arm_parameters_name_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ja.TwoLinkArm(**kwargs)


def test_closed_form_forward_dynamics_equals_generic(rng):
    """TwoLinkArm's fused forward dynamics against M^-1 (u - N - tau_d) from the parts."""
    from jaxarm.arm import RigidArm

    for kw in (dict(), dict(fv=(0.3, 0.1), fc=(0.2, 0.4), m1=1.7, a2=0.6, g=9.81)):
        arm = ja.TwoLinkArm(**kw)
        for _ in range(5):
            q, qd, u, td = (jnp.asarray(rng.uniform(-2, 2, 2)) for _ in range(4))
            np.testing.assert_allclose(arm.forward_dynamics(q, qd, u, td),
                                       RigidArm.forward_dynamics(arm, q, qd, u, td), rtol=1e-11, atol=1e-12)
