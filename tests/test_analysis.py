"""Classical analysis against polynomial roots, scipy.signal and simulation of the same linear model."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal

import jaxarm as ja
from jaxarm import analysis as an


def random_gains(rng, n):
    J = rng.uniform(0.2, 5.0, n)
    B = rng.uniform(0.0, 2.0, n)
    kp = np.exp(rng.uniform(np.log(1.0), np.log(1e4), n))
    kv = np.exp(rng.uniform(np.log(0.1), np.log(500), n))
    ki = np.exp(rng.uniform(np.log(1e-2), np.log(1e6), n))
    return J, B, kp, kv, ki


def sort_roots(r):
    return np.array(sorted(r, key=lambda z: (round(z.real, 6), z.imag)))


def test_poles_match_numpy_roots(rng):
    J, B, kp, kv, ki = random_gains(rng, 300)
    P2 = np.asarray(an.poles(an.pd_characteristic(J, B, kp, kv)))
    P3 = np.asarray(an.poles(an.pid_characteristic(J, B, kp, kv, ki)))
    for i in range(300):
        for got, poly in ((P2[i], [J[i], B[i] + kv[i], kp[i]]), (P3[i], [J[i], B[i] + kv[i], kp[i], ki[i]])):
            ref = np.roots(poly)
            scale = np.max(np.abs(ref))
            np.testing.assert_allclose(sort_roots(got), sort_roots(ref), atol=1e-7 * scale, rtol=1e-6)


def test_wn_zeta_and_critical_gains():
    kp, kv = an.critical_gains(np.array([10.0, 25.0, 50.0]))
    np.testing.assert_allclose(kp, [100, 625, 2500])
    np.testing.assert_allclose(kv, [20, 50, 100])
    wn, zeta = an.natural_frequency_damping(1.0, 0.0, kp, kv)
    np.testing.assert_allclose(wn, [10, 25, 50])
    np.testing.assert_allclose(zeta, 1.0)
    # a double pole at -wn
    p = np.asarray(an.poles(an.pd_characteristic(1.0, 0.0, kp, kv)))
    np.testing.assert_allclose(p.real, -np.array([[10, 10], [25, 25], [50, 50]]), rtol=1e-6)
    kp, kv = an.critical_gains(4.0, J=3.0, B=2.0)
    wn, zeta = an.natural_frequency_damping(3.0, 2.0, kp, kv)
    np.testing.assert_allclose([wn, zeta], [4.0, 1.0])


def test_routh_conditions_agree_with_pole_locations(rng):
    J, B, kp, kv, ki = random_gains(rng, 2000)
    poly = an.pid_characteristic(J, B, kp, kv, ki)
    stable_poles = np.max(np.asarray(an.poles(poly)).real, axis=-1) < 0
    rh = np.asarray(an.routh_hurwitz_stable(poly))
    bound = np.asarray(ki < an.routh_ki_bound(J, B, kp, kv))
    margin = np.abs(ki / np.asarray(an.routh_ki_bound(J, B, kp, kv)) - 1) > 1e-6
    assert 0.2 < stable_poles.mean() < 0.8  # both sides are sampled
    np.testing.assert_array_equal(rh[margin], stable_poles[margin])
    np.testing.assert_array_equal(bound[margin], stable_poles[margin])
    assert np.all(np.asarray(an.routh_hurwitz_stable(an.pd_characteristic(J, B, kp, kv))))
    assert not bool(an.routh_hurwitz_stable(jnp.array([1.0, -1.0, 2.0])))


def test_frequency_and_step_responses_match_scipy():
    J, B, kp, kv, ki, r = 3.0, 0.5, 2500.0, 100.0, 1000.0, 0.1
    t = np.linspace(0, 2, 2001)
    w = np.logspace(-1, 3, 50)
    (n_ref, d_ref), (n_dis, d_dis) = an.pid_transfer(J, B, kp, kv, ki, r)
    for num, den in ((n_ref, d_ref), (n_dis, d_dis)):
        _, ys = signal.step((np.trim_zeros(np.asarray(num), "f"), np.asarray(den)), T=t)
        np.testing.assert_allclose(an.step_response(num, den, t), ys, atol=1e-6 * np.max(np.abs(ys)) + 1e-9)
        _, H = signal.freqresp((np.trim_zeros(np.asarray(num), "f"), np.asarray(den)), w)
        np.testing.assert_allclose(an.frequency_response(num, den, w), H, rtol=1e-6)
    # zero steady-state error under PID (final value theorem) and dc gain 1/kp... of the PD disturbance path
    y = np.asarray(an.step_response(n_ref, d_ref, np.linspace(0, 60, 6001)))
    np.testing.assert_allclose(y[-1], 1.0, atol=1e-4)
    (n_pd, d_pd), (nd_pd, dd_pd) = an.pd_transfer(J, B, kp, kv, r)
    np.testing.assert_allclose(np.abs(an.frequency_response(nd_pd, dd_pd, np.array([1e-6]))), r / kp, rtol=1e-6)


def test_batched_step_responses():
    kp = jnp.array([100.0, 625.0, 2500.0])
    (num, den), _ = an.pd_transfer(1.0, 0.0, kp, 2 * jnp.sqrt(kp))
    t = np.linspace(0, 1, 501)
    y = np.asarray(an.step_response(num, den, t))
    assert y.shape == (3, 501)
    for i in range(3):
        _, ys = signal.step((np.trim_zeros(np.asarray(num[i]), "f"), np.asarray(den[i])), T=t)
        np.testing.assert_allclose(y[i], ys, atol=1e-7)


def test_step_response_matches_simulated_linear_joint():
    """The rollout on the JointModel plant gives the analytic PID step response (3.4-60)."""
    J, B = np.array([3.0, 1.0]), np.array([0.5, 0.2])
    kp, kv, ki = 400.0, 40.0, 300.0
    plant = ja.JointModel(J=J, B=B, r=(1.0, 1.0), d_scale=(1.0, 1.0))
    sim = ja.Simulation(ja.classical_pid, plant=plant, trajectory=ja.SetPoint((1.0, 1.0), (1.0, 1.0)),
                        x0=np.zeros(4), dt=1e-4, duration=2.0, dtype="float64")
    tr = ja.rollout(sim, ja.Gains(kp, kv, ki))
    t = np.asarray(tr.t)
    for j in range(2):
        (num, den), _ = an.pid_transfer(J[j], B[j], kp, kv, ki)
        y = np.asarray(an.step_response(num, den, t))
        # the rollout holds the input over each step and integrates eps by Euler: O(dt) apart
        np.testing.assert_allclose(tr.q[:, j], y, atol=5e-3)


def test_pd_steady_state_bound_and_disturbance_path():
    """A constant disturbance d on the linear joint leaves e_ss = r d / kp (3.4-55), inside (3.4-57)."""
    plant = ja.JointModel(J=(3.0, 1.0), B=(0.0, 0.0), r=(0.5, 0.5), d_scale=(1.0, 1.0))
    d = np.array([20.0, 8.0])
    sim = ja.Simulation(ja.classical_pd, plant=plant, trajectory=ja.SetPoint((0.0, 0.0), (0.0, 0.0)),
                        x0=np.zeros(4), tau_d=0.5 * d, duration=5.0, dtype="float64")
    kp = 400.0
    s = ja.evaluate(sim, ja.Gains(kp, 40.0))
    np.testing.assert_allclose(np.asarray(s.final_error), 0.5 * d / kp, rtol=1e-6)
    assert np.all(np.abs(np.asarray(s.final_error)) <= an.steady_state_error_bound(kp, np.array([29.4, 9.8]), 0.5))


def test_degree_checks():
    with pytest.raises(ValueError, match="degree"):
        an.poles(jnp.ones(5))
