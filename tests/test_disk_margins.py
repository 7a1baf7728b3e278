"""Disk margins of the sampled loop (jaxarm.analysis.disk): per loop against python-control's disk_margins
on an independently built transfer function, on the coupled loop against an independent transfer-matrix
sweep with the structured singular value's optimal scaling, and as a guarantee: gains anywhere in the disk's
range, on every joint at once, keep the loop stable."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import jaxarm as ja
from jaxarm.analysis import broken_loop_margins, loop_margins
from jaxarm.analysis.sampled import broken_loop_matrix, loop_matrix, zoh_arm, zoh_joint
from jaxarm.linalg import host_radius


def _siso(J, B, kp, kv, ki, T, delay, velocity, pole):
    Ad, Bd = zoh_joint(J, B, T)
    return [np.asarray(x, np.float64)[None] for x in broken_loop_matrix(
        Ad, Bd[:, None], kp, kv, ki, T, delay=delay, velocity=velocity, rate_pole=pole, integral=ki > 0)]


CASES = {  # J, B, kp, kv, ki, T, delay, velocity, rate pole
    "pid, 2 samples late": (0.7, 0.1, 4000.0, 60.0, 20000.0, 2e-3, 2, "measured", 0.0),
    "pd, differenced rate": (1.5, 0.0, 900.0, 45.0, 0.0, 1e-3, 0, "difference", 0.6),
    "pid, near the gain limit": (1.0, 0.0, 9.0e4, 160.0, 2.0e5, 1e-3, 1, "measured", 0.0),
    "pd, heavily damped": (2.0, 0.5, 100.0, 200.0, 0.0, 1e-3, 0, "measured", 0.0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_one_joint_disk_margins_equal_python_controls(case):
    """python-control builds the loop from transfer functions: the ZOH plants 1/(J s^2 + B s) and
    1/(J s + B), the integrator T/(z - 1) of the rollout's forward Euler, the rate filter
    (1 - p)(1 - 1/z)/T / (1 - p/z), the delay z^-d; same frequencies, skew 0."""
    control = pytest.importorskip("control")
    J, B, kp, kv, ki, T, d, velocity, p = CASES[case]
    z = control.tf([1, 0], [1], T)
    Pq = control.c2d(control.tf([1], [J, B, 0]), T, "zoh")
    if velocity == "measured":
        rate = control.c2d(control.tf([1], [J, B]), T, "zoh")
    else:
        rate = (1 - p) / T * (1 - z ** -1) / (1 - p * z ** -1) * Pq
    L = ((kp + ki * T / (z - 1)) * Pq + kv * rate) * z ** (-d) if d else (kp + ki * T / (z - 1)) * Pq + kv * rate
    omega = np.logspace(-2, np.log10(np.pi / T), 3000)
    dm, dgm_db, dpm = control.disk_margins(L, omega, skew=0.0)
    got = broken_loop_margins(*_siso(J, B, kp, kv, ki, T, d, velocity, p), T, omega=omega)
    np.testing.assert_allclose(got["disk_margin"][0], dm, rtol=1e-7)
    np.testing.assert_allclose(got["loop_disk_margin"][0, 0], dm, rtol=1e-7)
    if dm < 2:  # python-control reports 90 degrees beyond alpha = 2; the disk's own phase there is larger
        np.testing.assert_allclose(20 * np.log10(got["disk_gain_margin"][0]), dgm_db, rtol=1e-7)
        np.testing.assert_allclose(got["disk_phase_margin_deg"][0], dpm, rtol=1e-7)
    np.testing.assert_allclose(got["lower_disk_gain_margin"][0] * got["disk_gain_margin"][0], 1.0, rtol=1e-12)
    # the default grid, refined around its worst point, finds the peak at least as well as the fixed grid of
    # 3000 (on the near-marginal loop's sharp peak better: 0.0361 against 0.0362), at a frequency where
    # python-control's value is the same
    own = broken_loop_margins(*_siso(J, B, kp, kv, ki, T, d, velocity, p), T)
    assert dm * 0.99 <= own["disk_margin"][0] <= dm * (1 + 1e-9)
    there, _, _ = control.disk_margins(L, own["disk_frequency"], skew=0.0)
    np.testing.assert_allclose(own["disk_margin"][0], there, rtol=1e-7)


def test_the_near_marginal_loop_has_a_small_disk_and_an_unstable_one_none():
    J, B, kp, kv, ki, T, d, velocity, p = CASES["pid, near the gain limit"]
    near = broken_loop_margins(*_siso(J, B, kp, kv, ki, T, d, velocity, p), T)
    assert 0 < near["disk_margin"][0] < 0.2
    gone = broken_loop_margins(*_siso(J, B, 3 * kp, 3 * kv, 3 * ki, T, d, velocity, p), T)
    assert gone["disk_margin"][0] == 0 and gone["disk_gain_margin"][0] == 1 and gone["disk_phase_margin_deg"][0] == 0


def test_the_broken_loop_closed_is_the_loop():
    Ad, Bd = zoh_arm(np.array([[2.0, 0.8], [0.8, 1.0]]), np.diag([0.1, 0.2]), 1e-3)
    for velocity, delay in (("measured", 0), ("measured", 3), ("difference", 1)):
        A, B, C = broken_loop_matrix(Ad, Bd, [500.0, 300.0], [40.0, 20.0], [100.0, 50.0], 1e-3, delay=delay,
                                     velocity=velocity, rate_pole=0.3)
        want = loop_matrix(Ad, Bd, [500.0, 300.0], [40.0, 20.0], [100.0, 50.0], 1e-3, delay=delay,
                           velocity=velocity, rate_pole=0.3)
        np.testing.assert_array_equal(np.asarray(A + B @ C), np.asarray(want))


# a strongly coupled two-joint arm (M's off-diagonal 0.9 of the geometric mean), gains unequal per joint
M2 = np.array([[2.0, 1.15], [1.15, 0.82]])
K2 = dict(kp=np.array([2.5e4, 4.0e3]), kv=np.array([300.0, 30.0]), ki=np.array([6.0e4, 2.0e4]))
T2, D2 = 1e-3, 1


def _coupled():
    Ad, Bd = zoh_arm(M2, np.zeros((2, 2)), T2)
    A, B, C = broken_loop_matrix(Ad, Bd, K2["kp"], K2["kv"], K2["ki"], T2, delay=D2)
    return np.asarray(Ad), np.asarray(Bd), [np.asarray(x, np.float64)[None] for x in (A, B, C)]


def test_coupled_disk_margins_equal_an_independent_transfer_matrix_sweep():
    """L(z) = z^-d (diag(kp + ki T/(z - 1)) Pq(z) + diag(kv) Pv(z)), Pq, Pv the position and rate rows of
    (zI - Ad)^-1 Bd: each loop's margin 1/max|S_ii - 1/2| equals jaxarm's; the coupled one is
    1/max_w min_D sigma_max(D (S - I/2) D^-1), mu itself for two scalar blocks, with D optimised by SciPy at
    every frequency: jaxarm's balancing may only be more conservative, and by little."""
    Ad, Bd, loop = _coupled()
    omega = np.logspace(-1, np.log10(np.pi / T2), 1500)
    got = broken_loop_margins(*loop, T2, omega=omega)
    n = 2
    worst_loop, worst_mu = np.zeros(n), 0.0
    for w in omega:
        z = np.exp(1j * w * T2)
        Pz = np.linalg.solve(z * np.eye(2 * n) - Ad, Bd)
        L = z ** -D2 * ((K2["kp"] + K2["ki"] * T2 / (z - 1))[:, None] * Pz[:n] + K2["kv"][:, None] * Pz[n:])
        Mw = np.linalg.inv(np.eye(n) + L) - 0.5 * np.eye(n)
        worst_loop = np.maximum(worst_loop, np.abs(np.diag(Mw)))
        scaled = lambda s: np.linalg.norm(np.diag([np.exp(s), 1.0]) @ Mw @ np.diag([np.exp(-s), 1.0]), 2)  # noqa: E731
        worst_mu = max(worst_mu, minimize_scalar(scaled, bounds=(-20, 20), method="bounded",
                                                 options={"xatol": 1e-10}).fun)
    np.testing.assert_allclose(got["loop_disk_margin"][0], 1 / worst_loop, rtol=1e-8)
    assert got["disk_margin"][0] <= 1 / worst_mu * (1 + 1e-8)
    np.testing.assert_allclose(got["disk_margin"][0], 1 / worst_mu, rtol=1e-2)
    assert got["disk_margin"][0] < np.min(got["loop_disk_margin"][0])  # coupling costs margin here


def test_gains_in_the_coupled_disk_keep_the_loop_stable_on_every_joint_at_once():
    """Every joint's input scaled by its own real factor, anywhere in [gamma_min, gamma_max] of the coupled
    disk (its corners and random points, at 0.99 of the range), leaves the closed loop stable."""
    _, _, (A, B, C) = _coupled()
    got = broken_loop_margins(A, B, C, T2)
    lo, hi = got["lower_disk_gain_margin"][0], got["disk_gain_margin"][0]
    assert 0 < lo < 1 < hi
    span = np.log(np.array([lo, hi])) * 0.99
    rng = np.random.default_rng(3)
    factors = [np.exp([a, b]) for a in span for b in span] + list(np.exp(rng.uniform(*span, size=(64, 2))))
    closed = np.stack([A[0] + B[0] @ np.diag(f) @ C[0] for f in factors])
    assert np.all(host_radius(closed) < 1)


def test_loop_margins_of_the_book_arm_carry_disk_margins_inside_the_gain_margins():
    """The disk's real-axis range lies inside the classical gain margins (one factor on every gain is one
    factor on every joint's input); each joint alone has at least the coupled margin."""
    for law, delay in ((ja.classical_pid, 0), (ja.classical_pid, 1), (ja.pid_computed_torque, 1)):
        sim = ja.Simulation(law, plant=ja.TwoLinkArm(), trajectory=ja.Sinusoid(amplitude=(1.0, 1.0)),
                            duration=2.0, dt=1e-3, control_period=2e-3, u_max=np.inf, dtype="float64",
                            sensor=ja.Sensor(delay=delay))
        m = loop_margins(sim, ja.Gains(kp=[900.0, 900.0], kv=[55.0, 55.0], ki=[3000.0, 3000.0]))
        assert 0 < m["disk_margin"] <= np.min(m["loop_disk_margin"]) * (1 + 1e-9)
        assert m["lower_gain_margin"] <= m["lower_disk_gain_margin"] < 1 < m["disk_gain_margin"] <= m["gain_margin"]
        assert 0 < m["disk_phase_margin_deg"] < 90
    off = loop_margins(sim, ja.Gains(kp=[900.0, 900.0], kv=[55.0, 55.0], ki=[3000.0, 3000.0]), disk=False)
    assert "disk_margin" not in off


def test_a_lightly_damped_modes_narrow_peak_is_found():
    """PD at 100 rad/s with kv just above the kp T/2 the zero-order hold's half-sample lag takes away
    (5.5 against 5): zeta = 0.0025, a peak of relative width 0.5 %, narrower than the grid's spacing. The
    closed loop's own frequencies join the grid, so the refined margin equals python-control's on a grid
    of 40000 points across the peak; the plain grid alone overestimates the margin five times."""
    control = pytest.importorskip("control")
    J, kp, kv, T = 1.0, 1.0e4, 5.5, 1e-3
    loop = _siso(J, 0.0, kp, kv, 0.0, T, 0, "measured", 0.0)
    got = broken_loop_margins(*loop, T)["disk_margin"][0]
    Pq = control.c2d(control.tf([1], [J, 0, 0]), T, "zoh")
    Pv = control.c2d(control.tf([1], [J, 0]), T, "zoh")
    fine = np.concatenate([np.logspace(-1, np.log10(np.pi / T), 2000), np.linspace(99.0, 101.0, 40000)])
    want, _, _ = control.disk_margins(kp * Pq + kv * Pv, np.sort(fine), skew=0.0)
    np.testing.assert_allclose(got, want, rtol=1e-4)
    from jaxarm.analysis import frequency_grid

    plain = broken_loop_margins(*loop, T, omega=frequency_grid(T))["disk_margin"][0]
    assert 0 < got < 0.01 and plain > 4 * got


def _jax_peak(loop, T, **kw):
    import jax.numpy as jnp

    from jaxarm.analysis import disk_peak

    return np.asarray(disk_peak(*(jnp.asarray(x[0]) for x in loop), T, **kw))


@pytest.mark.parametrize("case", list(CASES))
def test_the_differentiable_disk_peak_equals_the_host_and_python_control(case):
    """analysis.disk_peak (JAX, pivoted solves, the trace-power bound of sigma_max: what --min-disk-margin
    bounds) on python-control's grid equals the host's margins and python-control's disk_margins; on its own
    grid, refined, it is within 1 % of the host's (which adds the closed loop's pole angles), and at most 1e-6 below."""
    control = pytest.importorskip("control")
    J, B, kp, kv, ki, T, d, velocity, p = CASES[case]
    loop = _siso(J, B, kp, kv, ki, T, d, velocity, p)
    omega = np.logspace(-2, np.log10(np.pi / T), 600)
    host = broken_loop_margins(*loop, T, omega=omega)
    got = _jax_peak(loop, T, omega=omega)
    np.testing.assert_allclose(1 / got[0], host["disk_margin"][0], rtol=1e-9)
    np.testing.assert_allclose(1 / got[1], host["loop_disk_margin"][0, 0], rtol=1e-9)
    z = control.tf([1, 0], [1], T)
    Pq = control.c2d(control.tf([1], [J, B, 0]), T, "zoh")
    rate = control.c2d(control.tf([1], [J, B]), T, "zoh") if velocity == "measured" else \
        (1 - p) / T * (1 - z ** -1) / (1 - p * z ** -1) * Pq
    L = ((kp + ki * T / (z - 1)) * Pq + kv * rate) * z ** (-d)
    dm, _, _ = control.disk_margins(L, omega, skew=0.0)
    np.testing.assert_allclose(1 / got[0], dm, rtol=1e-7)
    refined, full = 1 / _jax_peak(loop, T)[0], broken_loop_margins(*loop, T)["disk_margin"][0]
    # the goal refines three times to the host's three at a coarser start: a peak it finds sharper than the
    # host's own refinement does (by 2.8e-7 on the loop near its gain limit) leaves it that little below
    assert full * (1 - 1e-6) <= refined <= full * 1.01, (refined, full)


def test_the_differentiable_coupled_disk_margin_equals_the_hosts_with_its_gradient():
    """The coupled loop of the transfer-matrix test: the JAX balancing and trace-power bound equal the host's
    Osborne balancing and SVD on the same grid (1e-9); refined, within 0.1 % of the host's default; the
    gradient of the coupled margin against kp_2 equals central differences; the trace-power bound of
    sigma_max lies above numpy's SVD by at most n^(2^-20)."""
    import jax
    import jax.numpy as jnp

    from jaxarm.analysis import disk_peak
    from jaxarm.analysis.disk import SINGULAR_SQUARINGS, _top_singular

    _, _, loop = _coupled()
    omega = np.logspace(-1, np.log10(np.pi / T2), 400)
    host = broken_loop_margins(*loop, T2, omega=omega)
    got = _jax_peak(loop, T2, omega=omega)
    np.testing.assert_allclose(1 / got[0], host["disk_margin"][0], rtol=1e-9)
    np.testing.assert_allclose(1 / got[1:], host["loop_disk_margin"][0], rtol=1e-9)
    refined, full = 1 / _jax_peak(loop, T2)[0], broken_loop_margins(*loop, T2)["disk_margin"][0]
    assert full * (1 - 1e-9) <= refined <= full * 1.001, (refined, full)
    Ad, Bd = zoh_arm(M2, np.zeros((2, 2)), T2)

    def alpha(s):
        kp = jnp.asarray(K2["kp"]) * jnp.array([1.0, jnp.exp(s)])
        A, B, C = broken_loop_matrix(Ad, Bd, kp, K2["kv"], K2["ki"], T2, delay=D2)
        return 1.0 / disk_peak(A, B, C, T2)[0]

    g, h = float(jax.grad(alpha)(0.0)), 1e-6
    fd = (float(alpha(h)) - float(alpha(-h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4, abs=1e-8) and abs(g) > 1e-3
    rng = np.random.default_rng(0)
    for n in (1, 2, 7):
        Mx = rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))
        top, want = float(_top_singular(jnp.asarray(Mx))), np.linalg.svd(Mx, compute_uv=False)[0]
        assert want * (1 - 1e-12) <= top <= want * n ** (2.0 ** -(SINGULAR_SQUARINGS + 1)) * (1 + 1e-12)


def test_the_disk_goal_finds_a_narrow_peak_by_refinement():
    """The lightly damped loop above (zeta 0.0025, a peak 0.5 % wide, narrower than the grid's spacing): the
    goal's grid has no pole angles, but its refinement around the coarse worst point finds the peak, within
    1 % of the host's margin (measured 0.28 %, and 0.6 % at zeta 0.001) and never below it; the grid
    alone is more than ten times too high."""
    for kv in (5.5, 5.2):
        loop = _siso(1.0, 0.0, 1.0e4, kv, 0.0, 1e-3, 0, "measured", 0.0)
        host = broken_loop_margins(*loop, 1e-3)["disk_margin"][0]
        goal, plain = 1 / _jax_peak(loop, 1e-3)[0], 1 / _jax_peak(loop, 1e-3, refinements=0)[0]
        assert host * (1 - 1e-9) <= goal <= host * 1.01 and plain > 10 * host, (kv, host, goal, plain)
