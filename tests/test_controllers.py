"""Each law of Table 3.4-1 against hand-computed values, and closed-loop facts."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from jaxarm.trajectory import Reference
from tests.oracle import arm_terms

ARM = ja.TwoLinkArm()
Q, QD = jnp.array([0.3, -0.4]), jnp.array([0.5, 0.2])
REF = Reference(jnp.array([0.35, -0.3]), jnp.array([0.4, 0.0]), jnp.array([1.0, -2.0]))
E, ED = np.array([0.05, 0.1]), np.array([-0.1, -0.2])
GAINS = ja.Gains(kp=jnp.array([100.0, 50.0]), kv=jnp.array([20.0, 10.0]), ki=jnp.array([5.0, 2.0]))
OBS = ja.Observation(0.0, Q, QD, jnp.full(2, jnp.inf))
DT = 1e-3


def step(law, state=None, plant=ARM):
    state = law.init(2, jnp.float64) if state is None else state
    return law.step(GAINS, state, plant, OBS, REF, DT)


def test_classical_pd_and_pid():
    u, _ = step(ja.classical_pd)
    np.testing.assert_allclose(u, [20 * -0.1 + 100 * 0.05, 10 * -0.2 + 50 * 0.1])
    eps = jnp.array([0.2, -0.1])
    u, new = step(ja.classical_pid, ja.controllers.PIDState(eps))
    np.testing.assert_allclose(u, [3.0 + 5 * 0.2, 3.0 + 2 * -0.1])
    np.testing.assert_allclose(new.eps, eps + DT * E)


def test_pd_gravity_and_feedforward():
    _, _, G = arm_terms(np.asarray(Q), np.asarray(QD))
    u, _ = step(ja.pd_gravity)
    np.testing.assert_allclose(u, np.array([3.0, 3.0]) + G)
    u, _ = step(ja.acceleration_feedforward)
    np.testing.assert_allclose(u, np.array([3.0, 3.0]) + np.array([3.0, 1.0]) * np.array([1.0, -2.0]))


def test_computed_torque_laws():
    M, V, G = arm_terms(np.asarray(Q), np.asarray(QD))
    outer = np.array([1.0, -2.0]) + np.array([3.0, 3.0])
    u, _ = step(ja.pd_computed_torque)
    np.testing.assert_allclose(u, M @ outer + V + G, rtol=1e-12)
    eps = jnp.array([0.2, -0.1])
    u, new = step(ja.pid_computed_torque, ja.controllers.PIDState(eps))
    np.testing.assert_allclose(u, M @ (outer + np.array([1.0, -0.2])) + V + G, rtol=1e-12)
    np.testing.assert_allclose(new.eps, eps + DT * E)


def test_approximate_computed_torque():
    # (3.4-50) M_hat = I, N_hat = -qdd_d reduces it to independent joint PD (3.4-51)
    u, _ = step(ja.approximate_computed_torque())
    np.testing.assert_allclose(u, step(ja.classical_pd)[0], rtol=1e-12)
    # exact estimates reproduce PD computed torque
    exact = ja.approximate_computed_torque(
        lambda p, q: p.mass_matrix(q), lambda p, q, qd, ref: p.nonlinear(q, qd)
    )
    np.testing.assert_allclose(step(exact)[0], step(ja.pd_computed_torque)[0], rtol=1e-12)
    # a 20 % mass estimate error
    M, V, G = arm_terms(np.asarray(Q), np.asarray(QD))
    scaled = ja.approximate_computed_torque(lambda p, q: 0.8 * p.mass_matrix(q), lambda p, q, qd, ref: p.gravity(q))
    np.testing.assert_allclose(step(scaled)[0], 0.8 * M @ np.array([4.0, 1.0]) + G, rtol=1e-12)


def test_model_based_laws_divide_by_motor_input_gain():
    plant = ja.MotorDrivenArm(ARM, ja.Motor(km=0.05, R=2.0, r=0.1))
    b = 0.05 / (2.0 * 0.1)
    tau = np.asarray(plant.mass_matrix(Q) @ (REF.qddot + jnp.array([3.0, 3.0])) + plant.nonlinear(Q, QD))
    np.testing.assert_allclose(step(ja.pd_computed_torque, plant=plant)[0], tau / b, rtol=1e-12)


def test_exact_computed_torque_tracks_from_the_trajectory():
    """Started on the trajectory, the only error is the zero-order hold's.

    Holding qdd_d over a step of dt misses about jerk * dt / 2 of acceleration,
    which the loop turns into an error of about jerk dt / (2 kp): first order
    in dt, and zero in the limit, as the book saw at 1 ms.
    """
    kp = 100.0
    jerk = 0.1 * np.pi**3  # max |d3 q_d / dt3| of the book's sinusoid
    errs = []
    for dt in (1e-3, 5e-4):
        sim = ja.Simulation(ja.pd_computed_torque, duration=2.0, dt=dt, dtype="float64")
        errs.append(float(jnp.max(jnp.abs(ja.rollout(sim, ja.Gains.critical(10.0)).e))))
    assert errs[0] < 1.5 * jerk * 1e-3 / (2 * kp)
    assert 1.8 < errs[0] / errs[1] < 2.2


def test_pd_set_point_error_within_bound_3_4_57():
    """e_ss < r g_b / kp for PD set-point control (r = 1 for the bare arm)."""
    arm = ja.TwoLinkArm()
    target = jnp.array([0.4, 0.6])
    for kp in (200.0, 1000.0, 5000.0):
        sim = ja.Simulation(
            ja.classical_pd, trajectory=ja.SetPoint(q_final=target, q_initial=target),
            x0=jnp.concatenate([target, jnp.zeros(2)]), duration=8.0, dtype="float64",
        )
        s = ja.evaluate(sim, ja.Gains(kp=kp, kv=2 * np.sqrt(kp)))
        e_ss = np.abs(np.asarray(s.final_error))
        assert np.all(e_ss < np.asarray(arm.gravity_bound()) / kp)
        # and it is the gravity balance kp e = G(q_d - e), not a free pass
        G = np.asarray(arm.gravity(target - s.final_error))
        np.testing.assert_allclose(kp * np.asarray(s.final_error), G, rtol=1e-4)


def test_pid_removes_set_point_error():
    target = jnp.array([0.4, 0.6])
    sim = ja.Simulation(ja.classical_pid, trajectory=ja.SetPoint(target, (0.0, 0.0)),
                        x0=jnp.zeros(4), duration=10.0, dtype="float64")
    s = ja.evaluate(sim, ja.Gains(kp=400.0, kv=40.0, ki=800.0))
    assert np.all(np.abs(np.asarray(s.final_error)) < 1e-4)


def test_law_registry():
    assert ja.get_law("classical_pid") is ja.classical_pid
    assert "digital_pid" in ja.LAWS
    with pytest.raises(ValueError, match="law must be one of"):
        ja.get_law("bang_bang")


def test_registered_law_reaches_the_tuner_with_its_declared_loop_model():
    """laws.register: a law of one's own by name; the margins follow its declared loop_model, not its name."""
    from jaxarm import analysis, laws
    from tuning.config import TuneConfig
    from tuning.problem import build_problem

    mine = ja.register_law("test_my_pd", ja.classical_pd._replace(name="test_my_pd"), replace=True)
    opaque = ja.register_law("test_opaque_pd", lambda: ja.classical_pd._replace(name="test_opaque_pd",
                                                                               loop_model=None), replace=True)
    try:
        assert ja.get_law("test_my_pd") is mine and mine.loop_model == "independent"
        with pytest.raises(ValueError, match="registered already"):
            ja.register_law("test_my_pd", mine)
        with pytest.raises(TypeError, match="Controller"):
            ja.register_law("test_bad", lambda: 3)
        sim = ja.book_simulation(opaque, u_max=35.0, duration=0.2)
        assert analysis.loop_margins(sim, ja.Gains(2500.0, 100.0)) is None  # no model: not available
        sim = ja.book_simulation(mine, u_max=35.0, duration=0.2)
        assert analysis.loop_margins(sim, ja.Gains(2500.0, 100.0))["gain_margin"] > 1
        common = dict(duration=0.2, kp=[2500.0], kv=[100.0], ki=[0.0], scenario_set="nominal")
        assert build_problem(TuneConfig(law="test_my_pd", **common)).constraints.arms is not None
        assert build_problem(TuneConfig(law="test_opaque_pd", **common)).constraints.arms is None
    finally:
        for name in ("test_my_pd", "test_opaque_pd"):
            laws.LAWS.pop(name, None)


def test_approximate_computed_torque_declares_a_model_only_for_the_books_estimates():
    assert ja.approximate_computed_torque().loop_model == "independent"  # (3.4-50): independent joint PD
    custom = ja.approximate_computed_torque(lambda plant, q: plant.mass_matrix(q))
    assert custom.loop_model is None
    for law in ja.LAWS.values():
        assert law.loop_model in (None, "independent", "computed_torque")
    assert ja.with_antiwindup(ja.classical_pid, "clamping").loop_model == "independent"
    assert ja.digital_pid().loop_model is None
