"""Sampled-loop analysis against an independent computation (scipy's ZOH, numpy polynomial roots),
the margins against the nonlinear rollout, and the feasibility check."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal as sig

import jaxarm as ja
from jaxarm import analysis as an
from tests import oracle
from tuning.config import TuneConfig
from tuning.tuner import tune


def zoh_scipy(J, B, T):
    A = np.array([[0.0, 1.0], [0.0, -B / J]])
    Bm = np.array([[0.0], [1.0 / J]])
    Ad, Bd, *_ = sig.cont2discrete((A, Bm, np.eye(2), np.zeros((2, 1))), T, method="zoh")
    return Ad, Bd


def rho_independent(J, B, kp, kv, ki, T, delay=0, velocity="measured", p=0.0, integral=True):
    """max |root| of the closed-loop characteristic polynomial built from transfer functions.

    Plant: theta/u = N_th/D, theta'/u = N_om/D (scipy ss2tf of the ZOH model).  Law on
    measurements delayed by z^-d: u = -z^-d [(kp + ki T/(z - 1)) theta + kv r], r the
    measured rate or (1 - p)(z - 1)/(T (z - p)) theta.
    """
    J, B, kp, kv, ki, T, p = (float(x) for x in (J, B, kp, kv, ki, T, p))  # numpy scalars * poly1d are arrays
    Ad, Bd = zoh_scipy(J, B, T)
    num, D = sig.ss2tf(Ad, Bd, np.eye(2), np.zeros((2, 1)))
    Nth, Nom = np.trim_zeros(num[0], "f"), np.trim_zeros(num[1], "f")
    zd = np.poly1d([1.0] + [0.0] * delay)
    z1, zp = np.poly1d([1.0, -1.0]), np.poly1d([1.0, -p])
    D, Nth, Nom = np.poly1d(D), np.poly1d(Nth), np.poly1d(Nom)
    if velocity == "measured":
        if integral:
            char = zd * z1 * D + (kp * z1 + ki * T) * Nth + kv * z1 * Nom
        else:
            char = zd * D + kp * Nth + kv * Nom
    else:
        if integral:
            char = zd * z1 * zp * D + ((kp * z1 + ki * T) * zp + kv * (1 - p) / T * z1 * z1) * Nth
        else:
            char = zd * zp * D + (kp * zp + kv * (1 - p) / T * z1) * Nth
    return np.max(np.abs(np.roots(char.coeffs)))


def test_zoh_matches_scipy(rng):
    for J, B in [(0.17, 0.0), (1.0, 1e-9), (3.0, 0.5), (0.2, 200.0)]:
        for T in (1e-4, 1e-3, 2e-2):
            Ad, Bd = an.zoh_joint(J, B, T)
            Ad_s, Bd_s = zoh_scipy(J, B, T)
            np.testing.assert_allclose(Ad, Ad_s, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(Bd, Bd_s.ravel(), rtol=1e-10, atol=1e-18)


CASES = [
    dict(delay=0, velocity="measured", integral=True),
    dict(delay=0, velocity="measured", integral=False),
    dict(delay=2, velocity="measured", integral=True),
    dict(delay=1, velocity="difference", integral=True, p=0.3),
    dict(delay=0, velocity="difference", integral=False, p=0.0),
]


@pytest.mark.parametrize("case", CASES)
def test_spectral_radius_matches_polynomial_roots_on_random_and_near_unstable_gains(case, rng):
    case = dict(case)
    p = case.pop("p", 0.0)
    n = 12
    J = rng.uniform(0.1, 5.0, n)
    B = np.where(rng.uniform(size=n) < 0.5, 0.0, rng.uniform(0, 2, n))
    kp, kv, ki = rng.uniform(100, 5000, n), rng.uniform(5, 400, n), rng.uniform(0, 3000, n)
    T = 1e-3
    m = an.sampled_margins(J, B, kp, kv, ki, T, rate_pole=p, **case)
    got = np.asarray(an.spectral_radius(J, B, kp, kv, ki, T, rate_pole=p, **case))
    np.testing.assert_allclose(m["spectral_radius"], got, rtol=1e-12)
    for i in range(n):
        want = rho_independent(J[i], B[i], kp[i], kv[i], ki[i], T, p=p, **case)
        np.testing.assert_allclose(got[i], want, rtol=1e-6)
        gm = float(m["gain_margin"][i])
        if got[i] < 1 and np.isfinite(gm):
            # just inside / just outside the margin, by the independent computation
            inside = rho_independent(J[i], B[i], *(0.999 * gm * np.array([kp[i], kv[i], ki[i]])), T, p=p, **case)
            outside = rho_independent(J[i], B[i], *(1.001 * gm * np.array([kp[i], kv[i], ki[i]])), T, p=p, **case)
            assert inside < 1 < outside, (i, gm, inside, outside)
            dm = int(m["delay_margin"][i])
            extra = dict(case, delay=case["delay"] + dm)
            assert rho_independent(J[i], B[i], kp[i], kv[i], ki[i], T, p=p, **extra) < 1
            if dm < 10:
                extra["delay"] += 1
                assert rho_independent(J[i], B[i], kp[i], kv[i], ki[i], T, p=p, **extra) >= 1
        elif got[i] >= 1:
            assert gm < 1 and int(m["delay_margin"][i]) == -1


def test_coupled_arm_loop_against_scipy_and_the_modal_decomposition(rng):
    T = 1e-3
    M = np.array([[4.2, 1.3], [1.3, 0.9]])
    Bv = np.diag([0.4, 0.1])
    Ad, Bd = an.zoh_arm(M, Bv, T)
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), -Minv @ Bv]])
    Ad_s, Bd_s, *_ = sig.cont2discrete((A, np.vstack([np.zeros((2, 2)), Minv]), np.eye(4), np.zeros((4, 2))), T)
    np.testing.assert_allclose(Ad, Ad_s, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(Bd, Bd_s, rtol=1e-10, atol=1e-16)
    # one joint: the closed form
    np.testing.assert_allclose(an.zoh_arm(np.array([[0.3]]), np.array([[0.2]]), T)[1].ravel(),
                               an.zoh_joint(0.3, 0.2, T)[1], rtol=1e-12)
    # equal gains on a coupled, undamped arm: the loop splits into the modes of M (eigenvalues as J)
    lam = np.linalg.eigvalsh(M)
    Ad0, Bd0 = an.zoh_arm(M, np.zeros((2, 2)), T)
    for case in CASES[:4]:
        case = dict(case)
        p = case.pop("p", 0.0)
        kp, kv, ki = 2000.0, 300.0, 1500.0
        A_cl = an.loop_matrix(Ad0, Bd0, kp, kv, ki, T, rate_pole=p, **case)
        rho = np.max(np.abs(np.linalg.eigvals(np.asarray(A_cl))))
        modal = max(rho_independent(j, 0.0, kp, kv, ki, T, p=p, **case) for j in lam)
        np.testing.assert_allclose(rho, modal, rtol=1e-9)


def test_kv_limit_of_the_sampled_loop():
    # roughly kv T / J < 2 for the PD double integrator; the old default's kv=469 on J=0.17 is past it
    m = an.sampled_margins(0.1716, 0.0, 4323.4, 468.61, 2957.0, 1e-3)
    assert float(m["spectral_radius"]) > 1.5 and float(m["gain_margin"]) < 1
    book = an.sampled_margins(0.1716, 0.0, 2500.0, 100.0, 1000.0, 1e-3)
    assert float(book["spectral_radius"]) < 1 and float(book["gain_margin"]) > 3
    # the continuous loop has no upper gain limit, so its delay margin is what is left to compare
    c = an.continuous_margins(0.1716, 0.0, 2500.0, 100.0, 1000.0)
    assert 0 < float(c["delay_margin_s"]) < 0.01


@pytest.mark.parametrize("factor, stable", [(0.9, True), (1.1, False)])
@pytest.mark.parametrize("kp, kv", [(3000.0, 150.0), ((6000.0, 1500.0), (300.0, 60.0))])
def test_margin_predicts_the_nonlinear_rollout(kp, kv, factor, stable):
    # PD-gravity holding the arm at q*: the linearised loop is M(q*) q'' = u, sampled at 1 ms
    q_star = np.array([0.3, 0.6])
    sim = ja.Simulation(controller=ja.pd_gravity, trajectory=ja.SetPoint(q_final=q_star, q_initial=q_star),
                        x0=np.concatenate([q_star + 0.002, [0.0, 0.0]]), dt=2.5e-4, control_period=1e-3,
                        duration=2.0, dtype="float64")
    gains = ja.Gains(np.asarray(kp), np.asarray(kv))
    gm = float(an.loop_margins(sim, gains)["gain_margin"])
    if np.ndim(kp) == 0:  # equal gains: the decoupled joint at the smallest eigenvalue of M(q*)
        lam = np.linalg.eigvalsh(np.asarray(ja.TwoLinkArm().mass_matrix(jnp.asarray(q_star))))
        np.testing.assert_allclose(gm, float(an.sampled_margins(lam[0], 0.0, kp, kv, 0.0, 1e-3,
                                                                integral=False)["gain_margin"]), rtol=1e-9)
    g = factor * gm
    tr = ja.rollout(sim, ja.Gains(g * np.asarray(kp), g * np.asarray(kv)))
    tail = float(np.max(np.abs(np.asarray(tr.e)[-200:])))
    if stable:
        assert tail < 1e-4 and not bool(tr.summary.diverged)
    else:
        assert tail > 1e-2 or bool(tr.summary.diverged)


def test_loop_margins_of_the_book_arm():
    sim = ja.book_simulation(ja.classical_pid, u_max=35.0)
    m = an.loop_margins(sim, ja.Gains(2500.0, 100.0, 1000.0))
    np.testing.assert_allclose(m["J_low"], 3 - np.sqrt(8), rtol=1e-3)  # lambda_min of M at q2 ~ 0
    np.testing.assert_allclose(m["J_high"], [5.0, 1.0], rtol=1e-3)
    assert float(m["gain_margin"]) > 3 and int(m["delay_margin"]) == 2
    bad = an.loop_margins(sim, ja.Gains(4323.4, 468.61, 2957.0))
    assert np.all(np.asarray(bad["spectral_radius"]) > 1.5) and np.all(np.asarray(bad["delay_margin"]) == -1)
    # a delay in the sensor is part of the loop
    delayed = an.loop_margins(ja.book_simulation(ja.classical_pid, sensor=ja.Sensor(delay=2)), ja.Gains(2500.0, 100.0, 1000.0))
    assert np.all(np.asarray(delayed["delay_margin"]) == 0)
    assert an.loop_margins(ja.book_simulation(ja.digital_pid()), ja.Gains(2500.0, 100.0, 1000.0)) is None


def test_feasibility_against_numpy_inverse_dynamics():
    traj = ja.Sinusoid(amplitude=(0.8, 0.8), period=1.0)
    sim = ja.book_simulation(ja.classical_pid, u_max=(60.0, 20.0), trajectory=traj, duration=2.0, dtype="float64")
    f = an.feasibility(sim)
    t = np.linspace(0, 2.0, 2001)
    w = 2 * np.pi
    need = np.zeros(2)
    for ti in t:
        ph = w * ti + np.array([0.0, np.pi / 2])
        q, qd, qdd = 0.8 * np.sin(ph), 0.8 * w * np.cos(ph), -0.8 * w**2 * np.sin(ph)
        M, V, G = oracle.arm_terms(q, qd)
        need = np.maximum(need, np.abs(M @ qdd + V + G))
    np.testing.assert_allclose(f["required"], need, rtol=1e-9)
    assert not f["feasible"] and f["headroom"][1] < 1


def test_tuner_reports_an_infeasible_trajectory_before_tuning(tmp_path):
    lines = []
    cfg = TuneConfig(out=str(tmp_path), duration=0.2, iterations=1, starts=2, eval_every=1, scenario_set="nominal",
                     amplitude=[1.0, 1.0], period=0.5, u_max=[30.0, 30.0])
    r = tune(cfg, log=lines.append)
    assert any(line.startswith("infeasible") and "[30.0, 30.0]" in line for line in lines)
    assert r["feasibility"]["feasible"] is False and r["feasibility"]["required"][0] > 100
