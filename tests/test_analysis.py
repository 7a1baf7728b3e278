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


# --- adversarial cases for the poles, the disturbance path and the step response ---------------------


def poly_from_roots(roots):
    return np.real(np.poly(roots))


def assert_roots_close(got, poly, rel):
    ref = np.roots(poly)
    got = sort_roots(np.asarray(got))
    ref = sort_roots(ref)
    assert np.all(np.abs(got - ref) <= rel * np.abs(ref)), (got, ref)


def test_poles_of_the_reported_failure():
    # a stable loop was reported with a positive, non-existent pole (+6.137)
    p = np.asarray(an.pid_characteristic(0.05, 0.0, 4.0, 400.0, 0.01))
    r = np.asarray(an.poles(p))
    assert np.all(r.real < 0)
    assert_roots_close(r, p, 1e-9)


@pytest.mark.parametrize("family", ["near_double_far_fast", "triple", "spread_6_orders", "nearly_marginal"])
def test_poles_on_adversarial_families(family, rng):
    for _ in range(200):
        if family == "near_double_far_fast":
            slow = 10 ** rng.uniform(-4, -1)
            split = 10 ** rng.uniform(-8, -2)
            roots = [-slow * (1 + split), -slow * (1 - split), -10 ** rng.uniform(3, 5)]
            tol = 1e-4  # a near-double pair is conditioned like sqrt(eps / split)
        elif family == "triple":
            roots = [-10 ** rng.uniform(-2, 3)] * 3
            tol = 1e-4  # a triple root is determined to eps^(1/3)
        elif family == "spread_6_orders":
            roots = -np.sort(10 ** rng.uniform(-3, 3, 3))
            tol = 1e-9
        else:
            w = 10 ** rng.uniform(-1, 3)
            delta = w * 10 ** rng.uniform(-8, -4)
            roots = [-delta + 1j * w, -delta - 1j * w, -10 ** rng.uniform(-1, 3)]
            tol = 1e-9
        J = 10 ** rng.uniform(-2, 1)
        poly = J * poly_from_roots(roots)
        got = np.asarray(an.poles(poly))
        # every root is stable: the verdict may not flip, and the roots are where numpy puts them
        assert np.all(got.real < 0), (family, roots, got)
        if family not in ("near_double_far_fast", "triple"):
            assert_roots_close(got, poly, tol)
        else:
            np.testing.assert_allclose(np.sort(np.abs(got)), np.sort(np.abs(roots)), rtol=tol)
        # each root is a root: residual at rounding level of the polynomial's terms
        for z in got:
            terms = np.abs(poly) * np.abs(z) ** np.arange(3, -1, -1)
            assert np.abs(np.polyval(poly, z)) <= 1e-12 * terms.sum()


def test_pid_disturbance_path_is_minus_r_s_over_delta1():
    J, B, kp, kv, ki, r = 3.0, 0.5, 400.0, 40.0, 300.0, 0.5
    _, (num, den) = an.pid_transfer(J, B, kp, kv, ki, r)
    np.testing.assert_allclose(num, [0.0, -r, 0.0])  # (3.4-60)
    w = np.logspace(-2, 3, 20)
    s = 1j * w
    np.testing.assert_allclose(an.frequency_response(num, den, w),
                               -r * s / (J * s**3 + (B + kv) * s**2 + kp * s + ki), rtol=1e-12)
    # the rollout of the same linear joint under a unit step disturbance d (tau_d = r d)
    sim = ja.Simulation(ja.classical_pid, plant=ja.JointModel(J=(J,), B=(B,), r=(r,)),
                        trajectory=ja.SetPoint(q_final=(0.0,), q_initial=(0.0,)), x0=np.zeros(2),
                        dt=1e-4, duration=3.0, tau_d=r * 1.0, dtype="float64")
    tr = ja.rollout(sim, ja.Gains(kp, kv, ki))
    y = np.asarray(an.step_response(num, den, np.asarray(tr.t)))
    np.testing.assert_allclose(np.asarray(tr.q)[:, 0], y, atol=2e-3 * np.max(np.abs(y)))


def _partial_fractions(num, den, t):
    """Step response of num/den by 50-digit partial fractions (mpmath): the reference."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50

    def horner(c, z):  # descending coefficients
        acc = mp.mpf(0)
        for x in c:
            acc = acc * z + x
        return acc

    num = [mp.mpf(float(x)) for x in np.trim_zeros(np.asarray(num, float), "f")]
    dd = [mp.mpf(float(x)) for x in np.asarray(den, float)] + [mp.mpf(0)]  # H(s)/s
    try:
        roots = mp.polyroots(dd[::-1], maxsteps=200, extraprec=200, asc=True)
    except TypeError:  # mpmath before 1.4 takes descending coefficients only
        roots = mp.polyroots(dd, maxsteps=200, extraprec=200)
    deriv = [c * (len(dd) - 1 - i) for i, c in enumerate(dd[:-1])]
    return np.array([float(mp.re(sum(horner(num, p) / horner(deriv, p) * mp.exp(p * mp.mpf(float(ti)))
                                      for p in roots))) for ti in t])



def test_step_response_against_high_precision_partial_fractions():
    for (J, B, kp, kv, ki, horizon), tol in [((3.0, 0.5, 2500.0, 100.0, 1000.0, 2.0), 1e-13),
                                             ((1.0, 0.0, 2e6, 3e3, 1e6, 0.05), 1e-13),
                                             ((0.05, 0.0, 4.0, 400.0, 0.01, 2000.0), 5e-11)]:
        (num, den), _ = an.pid_transfer(J, B, kp, kv, ki)
        t = np.linspace(0.0, horizon, 101)
        ref = _partial_fractions(num, den, t)
        got = np.asarray(an.step_response(num, den, t))
        assert np.max(np.abs(got - ref)) <= tol * np.max(np.abs(ref))


def test_step_response_lightly_damped_over_long_horizons():
    """A loop of damping ratio 4e-5 over 21,000 cycles: within 1e-9 of max|y| on a coarse grid
    (200 cycles a sample, where jax.scipy.linalg.expm's step matrix lost 4e-6) and a fine one;
    and a lightly damped PID loop over a long horizon."""
    J, B_kv, kp = 1.305, 0.01708, 39504.5
    cases = [((np.array([kp]), np.array([J, B_kv, kp])), np.linspace(0.0, 764.0, 101)),
             ((np.array([kp]), np.array([J, B_kv, kp])), np.linspace(0.0, 764.0, 8001))]
    (num, den), _ = an.pid_transfer(2.0, 0.0, 1e4, 0.02, 1.0)  # zeta ~ 7e-5, ki far inside the Routh bound
    cases.append(((num, den), np.linspace(0.0, 500.0, 401)))
    for (num, den), t in cases:
        ref = _partial_fractions(num, den, t)
        got = np.asarray(an.step_response(num, den, t))
        assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_expm_against_mpmath_at_large_norms():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40
    rng = np.random.default_rng(3)
    mats = [np.array([[0.0, 174.0], [-174.0, -0.013]]) * 7.64, rng.normal(size=(4, 4)) * 30.0,
            np.array([[-1.0, 1e3], [0.0, -1.0]]), np.zeros((3, 3))]
    for A in mats:
        ref = np.array(mp.expm(mp.matrix(A.tolist())).tolist(), dtype=float)
        got = np.asarray(an.expm(jnp.asarray(A)))
        assert np.max(np.abs(got - ref)) <= 1e-12 * max(1.0, np.max(np.abs(ref))) * max(1.0, np.abs(A).sum(1).max())
