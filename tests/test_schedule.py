"""Gain schedules and the modal law: reduction to per-joint gains, closed forms, the margins at every
configuration against an independent numpy/scipy loop, the time-varying check, and a tuned schedule
against the best per-joint gains on an arm whose inertia varies 17-fold over the motion."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal as sig

import jaxarm as ja
from jaxarm import analysis as an
from jaxarm.schedule import gains_at, log_gain_rates
from tests import oracle
from tuning.config import TuneConfig
from tuning.params import from_params, gain_space, to_params
from tuning.problem import build_problem


@pytest.fixture(autouse=True)
def _x64():
    ja.enable_float64()


GAINS = ja.Gains(kp=np.array([900.0, 400.0]), kv=np.array([60.0, 30.0]), ki=np.array([300.0, 150.0]))


def _weights(seed, n=2, m=4, scale=0.3):
    rng = np.random.default_rng(seed)
    return tuple(scale * rng.standard_normal((n, m)) for _ in range(3))


def _sim(law, **kw):
    return ja.book_simulation(controller=law, **{"duration": 0.5, "dtype": "float64", **kw})


def _fields_equal(a, b):
    """Equal to rounding: the two are different compiled programs (XLA may order the sums differently)."""
    for f in ja.Summary._fields:
        x, y = getattr(a, f), getattr(b, f)
        if x is not None and not isinstance(x, dict):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-300, err_msg=f)


@pytest.mark.parametrize("harmonics", [0, 2])
def test_a_schedule_without_weights_is_the_per_joint_law_exactly(harmonics):
    law = ja.classical_pid
    sched = ja.scheduled(law, ja.FourierBasis(harmonics), 2)
    assert sched.params.kp_weights.shape == (2, 2 * harmonics)
    plain = ja.evaluate(_sim(law), GAINS)
    lifted = ja.evaluate(_sim(sched), GAINS)  # the wrapped law's gains lift to zero weights
    _fields_equal(plain, lifted)
    a = an.loop_margins(_sim(law), GAINS, points=8)
    b = an.loop_margins(_sim(sched), sched.lift(GAINS), points=8)
    for k in ("spectral_radius", "gain_margin", "delay_margin", "disk_margin"):
        np.testing.assert_allclose(b[k], a[k], rtol=1e-12, err_msg=k)


def test_the_schedule_is_its_closed_form_and_its_rate_the_derivative():
    basis = ja.FourierBasis(3)
    wp, wv, wi = _weights(1, m=6)
    params = ja.Schedule(GAINS, wp, wv, wi)
    rng = np.random.default_rng(2)
    qs = rng.uniform(-3, 3, (20, 2))
    k = gains_at(basis, params, qs)
    for name, W in (("kp", wp), ("kv", wv), ("ki", wi)):
        for q, got in zip(qs, np.asarray(getattr(k, name))):
            h = np.arange(1, 4) * q[1]  # scheduling joint: the second (index 1)
            phi = np.concatenate([np.cos(h), np.sin(h)])
            np.testing.assert_allclose(got, getattr(GAINS, name) * np.exp(W @ phi), rtol=1e-12)
    # d log k / dt along q(t) = q0 + t v: central differences of the closed form
    q0, v, e = qs[0], np.array([0.3, -1.7]), 1e-6
    rate = log_gain_rates(basis, params, q0, v)
    logk = lambda t: np.log(np.asarray(gains_at(basis, params, (q0 + t * v)[None]).kp[0]))  # noqa: E731
    np.testing.assert_allclose(np.asarray(rate.kp), (logk(e) - logk(-e)) / (2 * e), rtol=1e-6)


def test_the_scheduled_law_commands_the_wrapped_law_at_the_measured_configurations_gains():
    basis = ja.FourierBasis(2)
    sched = ja.scheduled(ja.classical_pid, basis, 2)
    params = ja.Schedule(GAINS, *_weights(3))
    plant = ja.TwoLinkArm()
    obs = ja.Observation(0.0, jnp.array([0.2, 1.1]), jnp.array([0.4, -0.3]), jnp.full(2, jnp.inf))
    ref = ja.Reference(jnp.array([0.25, 1.0]), jnp.array([0.5, -0.2]), jnp.zeros(2))
    state = ja.controllers.PIDState(eps=jnp.array([0.01, -0.02]))
    u, new = sched.step(params, state, plant, obs, ref, 1e-3)
    at = gains_at(basis, params, obs.q[None])
    g = ja.Gains(*(getattr(at, k)[0] for k in ("kp", "kv", "ki")))
    u_ref, new_ref = ja.classical_pid.step(g, state, plant, obs, ref, 1e-3)
    np.testing.assert_allclose(np.asarray(u), np.asarray(u_ref), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(new.eps), np.asarray(new_ref.eps), rtol=1e-13)


def test_a_schedule_is_refused_with_a_reason():
    with pytest.raises(ValueError, match="harmonics must be a whole number in"):
        ja.FourierBasis(-1)
    with pytest.raises(ValueError, match=r"joints: \(5,\) name a joint outside"):
        ja.scheduled(ja.classical_pd, ja.FourierBasis(1, joints=(5,)), 2)
    with pytest.raises(ValueError, match="n_joints must be"):
        ja.scheduled(ja.classical_pd, ja.FourierBasis(1), 0)
    with pytest.raises(ValueError, match="gain_schedule: law 'digital_pid' has no linear-loop model"):
        build_problem(TuneConfig(law="digital_pid", gain_schedule=1, duration=0.2))
    with pytest.raises(ValueError, match="routh keeps the base ki"):
        TuneConfig(gain_schedule=1, routh=True).validate()


def test_modal_law_is_its_closed_form_and_its_loop_the_unit_inertia_joint():
    """tau = M(q)(wn^2 e + 2 zeta wn e') + G(q) against the book's arm in numpy; its sampled loop's margins equal
    those of one unit-inertia joint under the same PD (scipy ZOH, numpy roots), at every configuration."""
    wn, zeta = np.array([30.0, 20.0]), np.array([0.8, 1.1])
    g = ja.Gains(kp=wn**2, kv=2 * zeta * wn)
    plant = ja.TwoLinkArm()
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd, e, ed = (rng.uniform(-2, 2, 2) for _ in range(4))
        obs = ja.Observation(0.0, jnp.asarray(q), jnp.asarray(qd), jnp.full(2, jnp.inf))
        ref = ja.Reference(jnp.asarray(q + e), jnp.asarray(qd + ed), jnp.zeros(2))
        u, _ = ja.modal_pd.step(g, (), plant, obs, ref, 1e-3)
        M, _, G = oracle.arm_terms(q, qd)
        np.testing.assert_allclose(np.asarray(u), M @ (wn**2 * e + 2 * zeta * wn * ed) + G, rtol=1e-12)
    m = an.loop_margins(_sim(ja.modal_pd), g, points=8, disk=False)
    T = 1e-3
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    Ad, Bd, *_ = sig.cont2discrete((A, np.array([[0.0], [1.0]]), np.eye(2), np.zeros((2, 1))), T, method="zoh")
    rho = max(max(abs(np.linalg.eigvals(Ad - Bd @ np.array([[kp, kv]])))) for kp, kv in zip(g.kp, g.kv))
    np.testing.assert_allclose(m["spectral_radius"], rho, rtol=1e-9)


def _numpy_loop_radius(q, kp, kv, T, factor=1.0):
    """Spectral radius of the coupled two-link loop linearised at q under sampled PD (measured rate, no delay),
    built independently: M from the oracle, ZOH by scipy, u = -factor (Kp q + Kv q')."""
    M, _, _ = oracle.arm_terms(q, np.zeros(2))
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]])
    B = np.vstack([np.zeros((2, 2)), Minv])
    Ad, Bd, *_ = sig.cont2discrete((A, B, np.eye(4), np.zeros((4, 2))), T, method="zoh")
    K = factor * np.hstack([np.diag(kp), np.diag(kv)])
    return max(abs(np.linalg.eigvals(Ad - Bd @ K)))


def test_a_schedules_margins_are_those_of_each_configuration_with_its_own_gains():
    """At each of 16 configurations spanning the elbow's range, jaxarm's margins of the scheduled loop equal
    an independent coupled loop closed with the gains the schedule has there: spectral radius, and the
    gain margin found by bisection on the numpy loop."""
    basis = ja.FourierBasis(2)
    sched = ja.scheduled(ja.classical_pd, basis, 2)
    wp, wv, _ = _weights(5, scale=0.4)
    g = ja.Gains(kp=np.array([4000.0, 2000.0]), kv=np.array([150.0, 60.0]))
    params = ja.Schedule(g, wp, wv, np.zeros((2, 4)))
    sim = _sim(sched)
    qs = np.stack([np.full(16, 0.3), np.linspace(-3.0, 3.0, 16)], 1)
    k = gains_at(basis, params, qs)
    radii = []
    for i, q in enumerate(qs):
        m = an.loop_margins(sim, params, at=q[None], disk=False)
        kp, kv = np.asarray(k.kp[i]), np.asarray(k.kv[i])
        rho = _numpy_loop_radius(q, kp, kv, 1e-3)
        np.testing.assert_allclose(m["spectral_radius"], rho, rtol=1e-9)
        lo, hi = 1.0, 1e3  # the numpy loop's gain margin by bisection
        assert _numpy_loop_radius(q, kp, kv, 1e-3, hi) > 1
        for _ in range(50):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if _numpy_loop_radius(q, kp, kv, 1e-3, mid) < 1 else (lo, mid)
        np.testing.assert_allclose(m["gain_margin"], lo, rtol=1e-6)
        radii.append(rho)
    every = an.loop_margins(sim, params, at=qs, disk=False)
    np.testing.assert_allclose(every["spectral_radius"], max(radii), rtol=1e-9)
    # the differentiable radius the tuner constrains sees the same configurations' gains
    arm = an.sampled_arm(sim, at=qs)
    assert abs(float(an.sampled_radius(arm, params)) - max(radii)) < 1e-5
    # the gains differ over the configurations: constant base gains would give another answer
    assert abs(an.loop_margins(_sim(ja.classical_pd), g, at=qs, disk=False)["gain_margin"] - every["gain_margin"]) > 0.01


def _numpy_transition(sim, params, basis):
    """|A_{N-1} ... A_0| of the PD loop along the book's motion, A_k built in numpy at q_d(kT)."""
    T = float(sim.period)
    N = int(round(sim.duration / T))
    Phi = np.eye(4)
    for kk in range(N):
        q = np.asarray(sim.trajectory(kk * T).q, float) * np.ones(2)
        k = gains_at(basis, params, q[None])
        kp, kv = np.asarray(k.kp[0]), np.asarray(k.kv[0])
        M, _, _ = oracle.arm_terms(q, np.zeros(2))
        A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]])
        B = np.vstack([np.zeros((2, 2)), np.linalg.inv(M)])
        Ad, Bd, *_ = sig.cont2discrete((A, B, np.eye(4), np.zeros((4, 2))), T, method="zoh")
        Phi = (Ad - Bd @ np.hstack([np.diag(kp), np.diag(kv)])) @ Phi
    return np.linalg.norm(Phi, 2)


def test_the_time_varying_check_simulates_the_loop_and_bounds_the_variation():
    basis = ja.FourierBasis(1, joints=(0, 1))  # the motion moves joint 1 most: schedule on both joints
    sched = ja.scheduled(ja.classical_pd, basis, 2)
    g = ja.Gains(kp=np.array([900.0, 400.0]), kv=np.array([60.0, 40.0]))
    sim = _sim(sched, duration=0.4, control_period=4e-3, x0=None)
    wp = np.array([[0.6, -0.4, 0.3, 0.2], [0.2, 0.5, -0.3, 0.1]])
    params = ja.Schedule(g, wp, 0.5 * wp, np.zeros((2, 4)))
    c = an.schedule_check(sim, params, grid=5)
    assert c["configurations"] == {"motion": 64, "workspace": 5}
    np.testing.assert_allclose(c["transition_final"], _numpy_transition(sim, params, basis), rtol=1e-6)
    # the largest d log kp / dt along the motion, by differences of the closed form at the control samples
    T = float(sim.period)
    t = np.arange(int(round(sim.duration / T))) * T
    qd = np.stack([np.asarray(sim.trajectory(x).q, float) * np.ones(2) for x in t])
    qdot = np.stack([np.asarray(sim.trajectory(x).qdot, float) * np.ones(2) for x in t])
    rates = np.abs(np.stack([np.asarray(log_gain_rates(basis, params, q, v).kp) for q, v in zip(qd, qdot)]))
    np.testing.assert_allclose(c["log_gain_rate"]["kp"], rates.max(0), rtol=1e-9)
    assert c["log_gain_rate"]["kp"][0] > 0.05
    assert c["stable"] and c["window_gain"] < 1 and c["transition_final"] < 1
    # a loop past its margin somewhere on the workspace: the check says so
    bad = ja.Schedule(ja.Gains(kp=g.kp, kv=np.array([600.0, 40.0])), wp, 0.5 * wp, np.zeros((2, 4)))
    worse = an.schedule_check(sim, bad, grid=5)
    assert worse["workspace"]["spectral_radius"] > 1 and not worse["stable"]
    with pytest.raises(ValueError, match="points must be a whole number >= 64"):
        an.schedule_check(sim, params, points=16)


def test_constant_gains_have_no_rate_and_the_lyapunov_bound_is_a_bound():
    sim = _sim(ja.classical_pd, duration=0.3, x0=None)
    c = an.schedule_check(sim, ja.Gains(kp=np.array([900.0, 400.0]), kv=np.array([60.0, 40.0])), grid=3)
    assert c["log_gain_rate"]["kp"] == [0.0, 0.0] and c["gain_drift"] == 1.0
    assert c["eta"] < 1 and c["stable"]  # the inertia varies a little over the book's motion


def test_the_tuner_space_takes_a_schedules_weights():
    sched = ja.scheduled(ja.classical_pid, ja.FourierBasis(2), 2)
    template = sched.lift(GAINS)
    from tuning.params import EXTRA_LEAVES

    space = gain_space(template, ("kp", "kv", "ki"), 2, True,
                       extra=tuple(EXTRA_LEAVES[k] for k in ("kp_weights", "kv_weights", "ki_weights")))
    assert space.size == 6 + 3 * 8
    params = ja.Schedule(GAINS, *_weights(6))
    theta = from_params(params, space)
    back = to_params(jnp.asarray(theta), space)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    assert back.kp_weights.shape == (2, 4)


def test_a_pd_schedules_result_lists_only_the_weights_its_law_reads():
    """A PD law never reads ki, so its schedule's ki weights (zeros the tuner never moves) stay out of the
    result's law_params and the report's gains line; a PID schedule lists all three."""
    from tuning.params import law_params

    params = ja.Schedule(GAINS, *_weights(9))
    assert set(law_params(params, integrating=False)) == {"kp_weights", "kv_weights"}
    full = law_params(params)
    assert set(full) == {"kp_weights", "kv_weights", "ki_weights"}
    np.testing.assert_allclose(full["ki_weights"], np.asarray(params.ki_weights), rtol=0)


def test_the_rollout_cost_gradient_in_the_weights_equals_central_differences():
    sched = ja.scheduled(ja.classical_pd, ja.FourierBasis(1), 2)
    sim = _sim(sched, duration=0.3)
    g = ja.Gains(kp=np.array([900.0, 400.0]), kv=np.array([60.0, 40.0]))

    def cost(w):
        return jnp.sum(ja.evaluate(sim, ja.Schedule(g, w, jnp.zeros((2, 2)), jnp.zeros((2, 2)))).ise)

    w0 = jnp.asarray(np.array([[0.2, -0.1], [0.3, 0.05]]))
    grad = np.asarray(jax.grad(cost)(w0))
    e = 1e-6
    for i in range(2):
        for j in range(2):
            d = np.zeros((2, 2))
            d[i, j] = e
            fd = (float(cost(w0 + d)) - float(cost(w0 - d))) / (2 * e)
            np.testing.assert_allclose(grad[i, j], fd, rtol=1e-5, atol=1e-12)


# an arm whose joint-1 inertia varies 17-fold over the motion (m2 = 4 kg: M11 = 9 + 8 cos q2, the elbow swept
# over 0..2.8 rad), under a 4 ms loop whose gain margin of 2 binds at the low-inertia end; with the polish,
# the per-joint result equals the external CMA-ES's best (docs/tuning.md): the best per-joint gains
VARYING = dict(m2=4.0, trajectory="sinusoid", amplitude=[0.5, 1.4], offset=[0.0, 1.4], period=4.0, duration=4.0,
               x0=[], control_period=0.004, u_max=[400.0, 150.0], kp=[2500.0], kv=[100.0], law="pd_gravity",
               scenario_set="nominal", iterations=20, polish=1000, float64=True,
               min_disk_margin=0.0, max_overshoot=float("inf"))  # as measured: before the deployability goals


@pytest.mark.slow
def test_a_tuned_schedule_beats_the_best_per_joint_gains_where_the_inertia_varies(tmp_path):
    from tuning.tuner import tune

    quiet = lambda s: None  # noqa: E731
    flat = tune(TuneConfig(out=str(tmp_path / "flat"), **VARYING), log=quiet)
    sched = tune(TuneConfig(out=str(tmp_path / "sched"), gain_schedule=1, **VARYING), log=quiet)
    assert flat["constraints"]["met"] and sched["constraints"]["met"]
    assert set(sched["tuned"]["law_params"]) == {"kp_weights", "kv_weights"}  # pd_gravity reads no ki
    # both meet the same constraints (gain margin 2, delay margin 1, the noise step) on the hard-limit model
    assert sched["tuned"]["margins"]["gain_margin"] >= 2.0 - 1e-3
    assert sched["tuned"]["cost"] < 0.75 * flat["tuned"]["cost"]
    s = sched["tuned"]["schedule"]
    assert s["stable"] and s["configurations"]["motion"] >= 64
    span = s["gain_range_over_motion"]["kp"]
    assert span["max"][0] > 3 * span["min"][0]  # joint 1's kp follows its inertia
    # the report names the criterion that decides "stable": the window gain, with the Lyapunov bound beside it
    from tuning.optimize import format_report

    line = next(x for x in format_report(sched).splitlines() if x.startswith("gain schedule over the motion"))
    assert f"window gain {s['window_gain']:.3g} over {s['settling_window']} samples" in line
    assert line.endswith(": stable")


def _schedule_result(law="classical_pid", harmonics=2, seed=7):
    c = TuneConfig(law=law, gain_schedule=harmonics).validate()
    wp, wv, wi = _weights(seed, m=2 * harmonics)
    gains = {"kp": [900.0, 400.0], "kv": [60.0, 30.0], "ki": [300.0, 150.0]}
    lp = {"kp_weights": wp.tolist(), "kv_weights": wv.tolist(), "ki_weights": wi.tolist()}
    return {"config": {**c.to_dict(), "u_max": c.u_max}, "tuned": {"gains": gains, "law_params": lp}}, (wp, wv, wi)


def test_a_schedule_exports_as_tables_whose_rule_gives_back_the_tuned_gains(tmp_path):
    """The YAML's tables, read back and interpolated by its own rule, give the schedule's gains: exactly at the
    grid's points, within the error the file states between them (which is small: under 1 %)."""
    yaml = pytest.importorskip("yaml")
    from tuning.export import main

    result, (wp, wv, wi) = _schedule_result()
    src = tmp_path / "result.json"
    src.write_text(__import__("json").dumps(result))
    out = tmp_path / "schedule.yaml"
    assert main([str(src), "--format", "schedule", "--out", str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    assert doc["law"] == "classical_pid" and doc["scheduling_joints"] == ["joint2"]
    grid = np.asarray(doc["grid_rad"])
    assert 0 < doc["max_interpolation_error"] < 0.01
    basis = ja.FourierBasis(2)
    params = ja.Schedule(ja.Gains(kp=np.array([900.0, 400.0]), kv=np.array([60.0, 30.0]),
                                  ki=np.array([300.0, 150.0])), wp, wv, wi)
    rng = np.random.default_rng(8)
    for qs, tol in ((np.stack([np.zeros(5), grid[[0, 7, 36, 50, 72]]], 1), 1e-12),
                    (rng.uniform(-np.pi, np.pi, (40, 2)), doc["max_interpolation_error"] * (1 + 1e-9))):
        want = gains_at(basis, params, qs)
        for k in ("kp", "kv", "ki"):
            for j, name in enumerate(("joint1", "joint2")):
                g = doc["gains"][k][name]
                got = g["base"] * np.interp(qs[:, 1], grid, g["factors"]["joint2"])
                np.testing.assert_allclose(got, np.asarray(getattr(want, k))[:, j], rtol=tol)


def test_targets_that_cannot_run_a_schedule_or_the_modal_form_refuse_it_with_the_reason():
    from tuning.export import ExportRefused, plan

    result, _ = _schedule_result()
    for fmt in ("ros2_control", "mujoco", "gazebo"):
        with pytest.raises(ExportRefused, match="does not interpolate them"):
            plan(result, fmt)
    modal, _ = _schedule_result(law="modal_pid")
    with pytest.raises(ExportRefused, match="full-matrix gain M\\(q\\) diag"):
        plan(modal, "schedule")
    modal["config"]["gain_schedule"] = 0
    with pytest.raises(ExportRefused, match="a per-joint PID cannot run it"):
        plan(modal, "ros2_control")
    with pytest.raises(ExportRefused, match="the result has constant gains"):
        plan(modal, "schedule")


def test_a_scheduled_modal_law_is_the_unit_inertia_joint_with_each_configurations_wn_and_zeta():
    """The modal form with a schedule of wn^2 and 2 zeta wn: at each configuration its sampled loop is the
    unit-inertia joint (scipy ZOH, numpy eigenvalues) closed with the schedule's values there, whatever M(q)."""
    basis = ja.FourierBasis(1)
    sched = ja.scheduled(ja.modal_pd, basis, 2)
    g = ja.Gains(kp=np.array([900.0, 400.0]), kv=np.array([48.0, 44.0]))
    wp, wv, _ = _weights(9, m=2, scale=0.5)
    params = ja.Schedule(g, wp, wv, np.zeros((2, 2)))
    T = 1e-3
    Ad, Bd, *_ = sig.cont2discrete((np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.eye(2),
                                    np.zeros((2, 1))), T, method="zoh")
    qs = np.stack([np.zeros(6), np.linspace(-2.5, 2.5, 6)], 1)
    k = gains_at(basis, params, qs)
    for i, q in enumerate(qs):
        m = an.loop_margins(_sim(sched), params, at=q[None], disk=False)
        rho = max(max(abs(np.linalg.eigvals(Ad - Bd @ np.array([[kp, kv]]))))
                  for kp, kv in zip(np.asarray(k.kp[i]), np.asarray(k.kv[i])))
        np.testing.assert_allclose(m["spectral_radius"], rho, rtol=1e-9)
