"""Set-point and disturbance step responses of the sampled loop (jaxarm.analysis.response) against
python-control's step responses and step_info on transfer functions built independently, and closed forms."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jaxarm as ja
from jaxarm.analysis import loop_responses, response_figures, step_responses
from jaxarm.analysis.sampled import broken_loop_matrix, zoh_arm, zoh_joint

CASES = {  # J, B, kp, kv, ki, T, delay, velocity, rate pole
    "pid, 2 samples late": (0.7, 0.1, 4000.0, 60.0, 20000.0, 2e-3, 2, "measured", 0.0),
    "pd": (1.5, 0.0, 900.0, 45.0, 0.0, 1e-3, 0, "measured", 0.0),
    "the book's pid, 1 sample late": (1.0, 0.0, 2500.0, 100.0, 1000.0, 1e-3, 1, "measured", 0.0),
    "pd, differenced rate": (1.5, 0.0, 900.0, 45.0, 0.0, 1e-3, 1, "difference", 0.5),
}


def _loop(J, B, kp, kv, ki, T, d, velocity, p):
    Ad, Bd = zoh_joint(J, B, T)
    return [np.asarray(x, np.float64)[None] for x in broken_loop_matrix(
        Ad, Bd[:, None], kp, kv, ki, T, delay=d, velocity=velocity, rate_pole=p, integral=ki > 0)]


@pytest.mark.parametrize("case", list(CASES))
def test_one_joints_step_responses_equal_python_controls(case):
    """python-control in state space (its transfer-function products cancel the plant's poles at z = 1 only
    to rounding): Q/R = K(z) Pq / (1 + L) with K = kp + ki T/(z - 1) acting on the error and the rate on the
    measurement alone, L = z^-d (K Pq + kv R), R the ZOH rate plant or the rate filter on Pq; Q/D = Pq/(1 + L)."""
    control = pytest.importorskip("control")
    J, B, kp, kv, ki, T, d, velocity, p = CASES[case]
    ss = control.ss
    z1 = ss(control.tf([1], [1, 0], T))
    Pq = ss(control.c2d(ss(control.tf([1], [J, B, 0])), T, "zoh"))
    if velocity == "measured":
        rate = ss(control.c2d(ss(control.tf([1], [J, B])), T, "zoh"))
    else:
        rate = ss(control.tf([(1 - p) / T, -(1 - p) / T], [1, -p], T)) * Pq
    K = kp + ss(control.tf([ki * T], [1, -1], T)) if ki else ss(control.tf([kp], [1], T))
    L = K * Pq + kv * rate
    for _ in range(d):
        L = L * z1
    horizon = 3.0
    loop = _loop(J, B, kp, kv, ki, T, d, velocity, p)
    q_step, q_dist = step_responses(*loop, T, delay=d, velocity=velocity, integral=ki > 0, horizon=horizon)
    t = np.arange(q_step.shape[1]) * T
    y = control.step_response(K * Pq * control.feedback(1, L), T=t).outputs
    np.testing.assert_allclose(q_step[0, :, 0] + 1, y, atol=1e-9)
    yd = control.step_response(Pq * control.feedback(1, L), T=t).outputs
    np.testing.assert_allclose(q_dist[0, :, 0], yd, atol=1e-12, rtol=1e-9)
    info = control.step_info(y, T=t, yfinal=1.0, SettlingTimeThreshold=0.02)
    got = response_figures(*loop, T, delay=d, velocity=velocity, integral=ki > 0, horizon=horizon)
    np.testing.assert_allclose(100 * got["overshoot"][0, 0], info["Overshoot"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got["settling_time"][0, 0], info["SettlingTime"], atol=1e-12)
    np.testing.assert_allclose(got["disturbance_peak"][0, 0], np.abs(yd).max(), rtol=1e-9)
    np.testing.assert_allclose(got["disturbance_final"][0, 0], abs(yd[-1]), rtol=1e-9, atol=1e-15)
    if ki:  # the integral removes a constant disturbance (slowly at the book's kp/ki = 2.5 s); PD is left kp^-1 off
        assert got["disturbance_final"][0, 0] < 0.5 * got["disturbance_peak"][0, 0]
    else:
        np.testing.assert_allclose(got["disturbance_final"][0, 0], 1 / kp, rtol=1e-6)


def test_an_unstable_loop_and_a_slow_one_are_marked():
    J, B, kp, kv, ki, T, d, velocity, p = CASES["pid, 2 samples late"]
    bad = response_figures(*_loop(J, B, 3 * kp, kv, 3 * ki, T, d, velocity, p), T, delay=d, integral=True)
    assert all(np.isinf(v).all() for v in bad.values())
    slow = response_figures(*_loop(1.0, 0.0, 1.0, 0.5, 0.0, 1e-3, 0, "measured", 0.0), 1e-3, integral=False,
                            horizon=1.0)  # omega_n = 1 rad/s: not settled within 1 s
    assert np.isinf(slow["settling_time"]).all() and np.isfinite(slow["overshoot"]).all()
    with pytest.raises(ValueError, match="delay=1"):
        response_figures(*_loop(1.0, 0.0, 1.0, 0.5, 0.0, 1e-3, 0, "measured", 0.0), 1e-3, delay=1, integral=False)


def test_each_joint_of_a_decoupled_arm_responds_as_that_joint_alone():
    """A diagonal inertia: the arm's per-joint figures are the single joints'."""
    T, kp, kv, ki = 1e-3, np.array([900.0, 400.0]), np.array([60.0, 25.0]), np.array([2000.0, 500.0])
    Ad, Bd = zoh_arm(np.diag([1.5, 0.4]), np.zeros((2, 2)), T)
    arm = [np.asarray(x, np.float64)[None] for x in broken_loop_matrix(Ad, Bd, kp, kv, ki, T, delay=1)]
    both = response_figures(*arm, T, delay=1)
    for j, J in enumerate((1.5, 0.4)):
        one = response_figures(*_loop(J, 0.0, kp[j], kv[j], ki[j], T, 1, "measured", 0.0), T, delay=1)
        for k in both:
            np.testing.assert_allclose(both[k][0, j], one[k][0, 0], rtol=1e-9, atol=1e-15)


def test_loop_responses_of_the_book_arm_are_the_worst_over_its_motion():
    sim = ja.Simulation(ja.classical_pid, plant=ja.TwoLinkArm(), trajectory=ja.Sinusoid(amplitude=(1.0, 1.0)),
                        duration=2.0, dt=1e-3, control_period=1e-3, u_max=np.inf, dtype="float64")
    r = loop_responses(sim, ja.Gains(kp=[2500.0, 2500.0], kv=[100.0, 100.0], ki=[1000.0, 1000.0]))
    assert set(r) == {"overshoot", "settling_time", "disturbance_peak", "disturbance_final"}
    assert all(np.asarray(v).shape == (2,) for v in r.values())
    assert np.all(r["overshoot"] > 0) and np.all(np.isfinite(r["settling_time"]))
    # the heavier the joint looks, the further a torque pushes it: joint 1 carries the whole arm
    assert r["disturbance_peak"][0] > 0
    assert loop_responses(sim, ja.Gains(kp=[2500.0, 2500.0], kv=[100.0, 100.0], ki=[1000.0, 1000.0]),
                          horizon=0.01)["settling_time"][0] == np.inf


def test_a_torque_step_reaches_a_computed_torque_loop_through_the_inverse_inertia():
    """PD computed torque closes a unit-inertia loop, but a torque d on joint j accelerates the arm by
    M(q)^-1 b d: its steady deviation is (b^-1 M(q))^-1_jj d / kp_j, largest where joint j looks lightest;
    with PD-gravity on the same arm it is d / kp_j, whatever M(q)."""
    from jaxarm import analysis

    sim = ja.Simulation(ja.pd_computed_torque, plant=ja.TwoLinkArm(), trajectory=ja.Sinusoid(amplitude=(1.0, 1.0)),
                        duration=2.0, dt=1e-3, control_period=1e-3, u_max=np.inf, dtype="float64")
    gains = ja.Gains(kp=np.array([100.0, 60.0]), kv=np.array([20.0, 14.0]), ki=np.zeros(2))
    r = loop_responses(sim, gains, points=12, horizon=6.0)
    M = np.asarray(analysis.simulation._mass_matrices(sim.plant, analysis.configurations(sim, 12)), np.float64)
    M = M / np.broadcast_to(np.asarray(sim.plant.input_gain(), float), (2,))[None, :, None]  # b^-1 M
    want = np.linalg.inv(M).diagonal(axis1=1, axis2=2).max(axis=0) / gains.kp
    np.testing.assert_allclose(r["disturbance_final"], want, rtol=1e-6)
    pdg = loop_responses(dataclasses.replace(sim, controller=ja.pd_gravity), ja.Gains(kp=[2500.0, 900.0],
                         kv=[100.0, 45.0], ki=[0.0, 0.0]), points=12, horizon=6.0)
    np.testing.assert_allclose(pdg["disturbance_final"], 1.0 / np.array([2500.0, 900.0]), rtol=1e-6)


@pytest.mark.parametrize("law,delay,velocity", [("classical_pid", 0, "measured"), ("classical_pid", 2, "measured"),
                                                ("classical_pid", 1, "difference"), ("pd_gravity", 0, "measured"),
                                                ("pid_computed_torque", 1, "measured")])
def test_the_differentiable_overshoot_equals_the_host_responses(law, delay, velocity):
    """analysis.sampled_overshoot (lax.scan, what the tuner's max_overshoot bounds) against response_figures
    (numpy) on the same loops of the book arm over its motion, float64, with its gradient against central
    differences; a set of gains that destabilises the loop gives a large or not-finite overshoot."""
    import jax

    from jaxarm import analysis

    law_fn = getattr(ja, law)
    sensor = ja.Sensor(delay=delay, velocity=velocity, rate_pole=0.3 if velocity == "difference" else 0.0)
    sim = ja.Simulation(law_fn, plant=ja.TwoLinkArm(), trajectory=ja.Sinusoid(amplitude=(1.0, 1.0)), duration=2.0,
                        dt=1e-3, control_period=1e-3, u_max=np.inf, sensor=sensor, dtype="float64")
    ct = law == "pid_computed_torque"
    gains = ja.Gains(kp=np.array([100.0, 60.0] if ct else [2500.0, 900.0]), kv=np.array([20.0, 14.0] if ct else [100.0, 45.0]),
                     ki=np.array([0.0, 0.0]) if law == "pd_gravity" else np.array([200.0, 90.0] if ct else [1000.0, 3000.0]))
    arm = analysis.sampled_arm(sim, points=12)
    got = np.asarray(jax.jit(lambda g: analysis.sampled_overshoot(arm, g))(gains))
    want = analysis.loop_responses(sim, gains, points=12)["overshoot"]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.all(got > 0.0) or law == "pd_gravity"
    # the settling and disturbance forms against the host's responses: the late excursion equals the largest
    # deviation from sample floor(Ts / T) on, below 2 % exactly where the host's settling time is within Ts
    settle = 0.4
    full = jax.jit(lambda g: analysis.sampled_responses(arm, g, settle_after=settle, disturbance=True))(gains)
    np.testing.assert_allclose(np.asarray(full["overshoot"]), want, rtol=1e-9, atol=1e-12)
    host = analysis.loop_responses(sim, gains, points=12)
    np.testing.assert_allclose(np.asarray(full["disturbance_peak"]), host["disturbance_peak"], rtol=1e-9, atol=1e-15)
    A, B, C = (np.asarray(x) for x in analysis.simulation._broken_loops(
        arm.Ad, arm.Bd, *analysis.simulation._arm_gains(arm, gains),
        arm.T, arm.rate_pole, delay=arm.delay, velocity=arm.velocity, integral=arm.integral))
    q_step, _ = analysis.step_responses(A, B, C, arm.T, delay=arm.delay, velocity=arm.velocity, integral=arm.integral)
    late = np.abs(q_step[:, int(round(settle / arm.T)):]).max(axis=(0, 1))
    np.testing.assert_allclose(np.asarray(full["settle_excursion"]), late, rtol=1e-9, atol=1e-15)
    for j in range(2):
        ts = analysis.response_figures(A, B, C, arm.T, delay=arm.delay, velocity=arm.velocity,
                                       integral=arm.integral)["settling_time"][:, j].max()
        assert (late[j] <= analysis.SETTLING) == (ts <= settle + 1e-9), (j, late[j], ts)
    # the gradient a tuner follows: d overshoot_1 / d kp_2 by central differences
    f = lambda s: analysis.sampled_overshoot(arm, ja.Gains(gains.kp * _scale(s), gains.kv, gains.ki))[0]  # noqa: E731
    g = float(jax.grad(f)(0.0))
    h = 1e-5
    fd = (float(f(h)) - float(f(-h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4, abs=1e-9)
    wild = ja.Gains(gains.kp * (40.0 if ct else 8.0), gains.kv * 0.05, gains.ki)
    bad = np.asarray(analysis.sampled_overshoot(arm, wild))
    assert np.all(~np.isfinite(bad) | (bad > 10.0))


def _scale(s):
    """exp(s) on joint 2's entry only, 1 on joint 1's."""
    import jax.numpy as jnp

    return jnp.array([1.0, 0.0]) + jnp.array([0.0, 1.0]) * jnp.exp(s)
