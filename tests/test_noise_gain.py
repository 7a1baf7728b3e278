"""The noise-to-torque gain (jaxarm.analysis.noise): the discrete Lyapunov solution against SciPy's, near
the stability boundary too, and against the torque statistics of long noisy rollouts of a linear plant
through jaxarm's own sensor chain (noise, delay line, rate filter, encoder)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
import scipy.linalg as sla

import jaxarm as ja
from jaxarm.analysis.noise import noise_gain, stationary_covariance
from jaxarm.analysis.sampled import noisy_loop_matrix, zoh_arm
from jaxarm.motor import JointModel

J, B, T = np.array([3.0, 1.0]), np.array([0.5, 0.2]), 1e-3
KP, KV, KI = np.array([400.0, 200.0]), np.array([40.0, 15.0]), np.array([300.0, 100.0])


@pytest.mark.parametrize("radius", [0.5, 0.99, 0.99999])
def test_doubling_solves_the_discrete_lyapunov_equation_as_scipy_does(radius):
    """A random non-normal matrix scaled to spectral radius ``radius`` (up to 1 - 1e-5, where the series
    needs ~1e6 terms to settle): the doubling sum equals SciPy's solve_discrete_lyapunov."""
    rng = np.random.default_rng(int(radius * 1e5))
    A = rng.normal(size=(6, 6)) + 3 * np.triu(rng.normal(size=(6, 6)), 1)
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    Q = rng.normal(size=(6, 2))
    Q = Q @ Q.T
    P = np.asarray(stationary_covariance(A, Q))
    want = sla.solve_discrete_lyapunov(A, Q)
    np.testing.assert_allclose(P, want, rtol=1e-7 if radius < 0.9999 else 1e-5, atol=1e-9 * np.abs(want).max())
    assert np.all(np.isinf(np.asarray(stationary_covariance(A * 1.001 / radius, Q))))  # unstable: no variance


def test_the_loop_with_noise_inputs_is_the_loop():
    """Its A, restricted to the loop's own state, is loop_matrix's (the noise only drives it)."""
    from jaxarm.analysis.sampled import loop_matrix

    Ad, Bd = zoh_arm(np.diag(J), np.diag(B), T)
    for kw in (dict(), dict(delay=2, velocity="difference", rate_pole=0.3), dict(integral=False, delay=1)):
        A0 = np.asarray(loop_matrix(Ad, Bd, KP, KV, KI, T, **kw))
        A, C, G = (np.asarray(x) for x in noisy_loop_matrix(Ad, Bd, KP, KV, KI, T, **kw))
        m = A0.shape[0]
        np.testing.assert_array_equal(A[:m, :m], A0)
        assert A.shape == (m + 4, m + 4) and C.shape == (2, m + 4) and G.shape == (m + 4, 4)
        assert not np.any(A[m:])  # the noise of the next sample comes in through G alone


def _noise_part(sensor, traj, duration=10.0, keys=8):
    """u_k of noisy rollouts minus the noiseless rollout's (the plant and the law are linear, so the
    difference is the noise's response alone), per control sample, the first second dropped."""
    plant = JointModel(J=J, B=B)

    def sim(s):
        return ja.Simulation(ja.classical_pid, plant=plant, trajectory=traj, dt=T / 4, duration=duration,
                             control_period=T, u_max=np.inf, sensor=s, dtype="float64")

    clean_sensor = dataclasses.replace(sensor, noise_std=None, rate_noise_std=None, quantum=None)
    gains = ja.Gains(KP, KV, KI)
    clean = np.asarray(ja.rollout(sim(clean_sensor), gains).u_cmd)[::4]
    u = np.stack([np.asarray(ja.rollout(dataclasses.replace(sim(sensor), key=k), gains).u_cmd)[::4] - clean
                  for k in jax.random.split(jax.random.PRNGKey(0), keys)])
    u = u[:, int(round(1.0 / T)):]
    return np.sqrt(np.mean(u ** 2, axis=(0, 1))), np.sqrt(np.mean(np.diff(u, axis=1) ** 2, axis=(0, 1)))


def _predicted(sensor):
    Ad, Bd = zoh_arm(np.diag(J), np.diag(B), T)
    g = noise_gain(Ad, Bd, KP, KV, KI, T, noise_std=sensor.noise_std or 0.0,
                   rate_noise_std=sensor.rate_noise_std or 0.0, quantum=sensor.quantum or 0.0, delay=sensor.delay,
                   velocity=sensor.velocity, rate_pole=sensor.rate_pole)
    return np.asarray(g.u_rms), np.asarray(g.du_rms)


STILL = ja.SetPoint(q_final=np.zeros(2), q_initial=np.zeros(2))
MOVING = ja.Sinusoid(amplitude=np.array([1.0, 1.0]), period=2.0, phase=np.array([0.0, 1.0]), offset=np.zeros(2))
ENCODER = 2 * np.pi / 4096  # 12 bits: 1.53 mrad


@pytest.mark.parametrize("sensor, tol_u, tol_du", [
    # white noise: exact up to the sampling error of 8 x 9000 samples (measured: within 0.3 %)
    (ja.Sensor(noise_std=1e-3, rate_noise_std=1e-2), 0.02, 0.02),
    (ja.Sensor(noise_std=1e-3, delay=1, velocity="difference", rate_pole=0.5), 0.02, 0.02),
    # an encoder's rounding counted as noise of variance q^2/12 while the joint moves: an approximation
    # (the error is not white from sample to sample; measured: u within 0.5 %, its steps 5-7 % low alone)
    (ja.Sensor(noise_std=1e-3, quantum=ENCODER, delay=1, velocity="difference", rate_pole=0.5), 0.03, 0.03),
    (ja.Sensor(quantum=ENCODER), 0.03, 0.10),
], ids=["noise, measured rate", "noise, delay, filtered difference", "noise and 12-bit encoder, moving",
        "12-bit encoder alone, moving"])
def test_the_lyapunov_noise_gain_is_what_noisy_rollouts_of_a_linear_plant_show(sensor, tol_u, tol_du):
    traj = STILL if sensor.quantum is None else MOVING
    u_sim, du_sim = _noise_part(sensor, traj)
    u_pred, du_pred = _predicted(sensor)
    np.testing.assert_allclose(u_sim, u_pred, rtol=tol_u)
    np.testing.assert_allclose(du_sim, du_pred, rtol=tol_du)


def test_the_noise_gain_is_linear_in_the_noise_and_infinite_for_an_unstable_loop():
    Ad, Bd = zoh_arm(np.diag(J), np.diag(B), T)
    one = noise_gain(Ad, Bd, KP, KV, KI, T, noise_std=1.0)
    two = noise_gain(Ad, Bd, KP, KV, KI, T, noise_std=2.0)
    np.testing.assert_allclose(np.asarray(two.u_rms), 2 * np.asarray(one.u_rms), rtol=1e-12)
    # white position noise reaches u at least through kp directly (u = kp (q_d - q - n) + ...)
    assert np.all(np.asarray(one.u_rms) >= KP)
    bad = noise_gain(Ad, Bd, KP * 1e4, KV, KI, T, noise_std=1.0)
    assert np.all(np.isinf(np.asarray(bad.u_rms)))


@pytest.mark.parametrize("law, gains", [
    (ja.classical_pid, ja.Gains(np.array([2500.0, 2500.0]), np.array([100.0, 100.0]), np.array([1000.0, 1000.0]))),
    (ja.pd_computed_torque, ja.Gains(np.array([400.0, 400.0]), np.array([40.0, 40.0]))),
], ids=["classical PID", "PD computed torque"])
def test_the_arm_s_noise_gain_is_what_its_noisy_nonlinear_rollouts_show(law, gains):
    """loop_noise on the book's arm held at a pose (linearised there; computed torque's outer loop mapped
    through M(q)) against the noise's share of u in rollouts of the nonlinear arm, with noise small
    enough (1e-5 rad) for the arm to stay linear about the pose."""
    from jaxarm import analysis as an

    q0 = np.array([0.3, 0.8])
    sensor = ja.Sensor(noise_std=1e-5, rate_noise_std=1e-4)

    def sim(s):
        return ja.Simulation(law, plant=ja.TwoLinkArm(), trajectory=ja.SetPoint(q_final=q0, q_initial=q0),
                             x0=np.concatenate([q0, np.zeros(2)]), dt=T / 2, duration=6.0, control_period=T,
                             u_max=np.inf, sensor=s, dtype="float64")

    clean = np.asarray(ja.rollout(sim(ja.Sensor()), gains).u_cmd)[::2]
    u = np.stack([np.asarray(ja.rollout(dataclasses.replace(sim(sensor), key=k), gains).u_cmd)[::2] - clean
                  for k in jax.random.split(jax.random.PRNGKey(1), 8)])[:, 1000:]
    want = an.loop_noise(sim(sensor), gains, points=4)
    np.testing.assert_allclose(np.sqrt(np.mean(u ** 2, axis=(0, 1))), want["u_rms"], rtol=0.03)
    np.testing.assert_allclose(np.sqrt(np.mean(np.diff(u, axis=1) ** 2, axis=(0, 1))), want["du_rms"], rtol=0.03)
    assert an.loop_noise(sim(ja.Sensor()), gains)["u_rms"].tolist() == [0.0, 0.0]  # a sensor without noise
