"""The rollout against an independent numpy simulation, batching, precision, digital control."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from tests import oracle

STEPS = 1500


def book(controller, **kw):
    kw.setdefault("duration", STEPS * 1e-3)
    kw.setdefault("dtype", "float64")
    return ja.book_simulation(controller, **kw)


@pytest.mark.parametrize(
    "law, name, gains, u_max",
    [
        (ja.classical_pd, "pd", (625.0, 50.0, 0.0), np.inf),
        (ja.classical_pid, "pid", (2500.0, 100.0, 1000.0), 35.0),
        (ja.pd_gravity, "pd_gravity", (100.0, 20.0, 0.0), np.inf),
        (ja.pd_computed_torque, "ct", (100.0, 20.0, 0.0), 20.0),
    ],
)
def test_rollout_matches_numpy_oracle(law, name, gains, u_max):
    kp, kv, ki = gains
    tr = ja.rollout(book(law, u_max=u_max), ja.Gains(kp, kv, ki))
    q, u_cmd, u_app, x_final = oracle.simulate(name, kp, kv, ki, steps=STEPS, u_max=u_max)
    np.testing.assert_allclose(tr.q, q, rtol=0, atol=1e-11)
    np.testing.assert_allclose(tr.u_cmd, u_cmd, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(tr.u_applied, u_app, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(tr.x_final, x_final, atol=1e-10)


def test_disturbance_matches_oracle():
    tr = ja.rollout(book(ja.classical_pd, tau_d=1.0), ja.Gains(100.0, 20.0))
    q, *_ = oracle.simulate("pd", 100.0, 20.0, steps=STEPS, tau_d=1.0)
    np.testing.assert_allclose(tr.q, q, atol=1e-11)
    # the same disturbance given as a function of time
    tr2 = ja.rollout(book(ja.classical_pd, disturbance_fn=lambda t: jnp.ones(2)), ja.Gains(100.0, 20.0))
    np.testing.assert_allclose(tr2.q, q, atol=1e-11)


def test_summary_equals_sums_over_the_trace():
    sim = book(ja.classical_pid, u_max=35.0, cost_window=(0.5, 1.2))
    tr = ja.rollout(sim, ja.Gains(2500.0, 100.0, 1000.0))
    s, dt = tr.summary, 1e-3
    w = (tr.t >= 0.5) & (tr.t < 1.2)
    np.testing.assert_allclose(s.ise, dt * np.sum(np.asarray(tr.e)[w] ** 2, 0), rtol=1e-12)
    np.testing.assert_allclose(s.itae, dt * np.sum((tr.t[:, None] * np.abs(tr.e))[w], 0), rtol=1e-12)
    np.testing.assert_allclose(s.max_abs_error, np.max(np.abs(tr.e)[w], 0))
    np.testing.assert_allclose(s.peak_error, np.max(np.abs(tr.e), 0))
    np.testing.assert_allclose(s.effort, dt * np.sum(tr.u_applied**2, 0), rtol=1e-12)
    np.testing.assert_allclose(s.excess, dt * np.sum(np.maximum(np.abs(tr.u_cmd) - 35, 0) ** 2, 0), rtol=1e-12)
    np.testing.assert_allclose(s.peak_command, np.max(np.abs(tr.u_cmd), 0))
    np.testing.assert_allclose(s.window_time, 0.7, rtol=1e-9)
    ev = ja.evaluate(sim, ja.Gains(2500.0, 100.0, 1000.0))
    for a, b in zip(jax.tree.leaves(ev), jax.tree.leaves(s)):
        np.testing.assert_array_equal(a, b)


def test_vmapped_batch_equals_loop_and_chunks():
    sim = book(ja.classical_pid, u_max=35.0, duration=0.5)
    rng = np.random.default_rng(1)
    kp, kv, ki = rng.uniform(50, 3000, 7), rng.uniform(5, 120, 7), rng.uniform(0, 1000, 7)
    batch = ja.evaluate_batch(sim, ja.Gains(kp, kv, ki))
    chunked = ja.evaluate_batch(sim, ja.Gains(kp, kv, ki), chunk_size=3)
    vm = jax.vmap(lambda g: ja.evaluate(sim, g))(ja.Gains(jnp.asarray(kp), jnp.asarray(kv), jnp.asarray(ki)))
    for i in range(7):
        one = ja.evaluate(sim, ja.Gains(kp[i], kv[i], ki[i]))
        for a, b, c, d in zip(*map(jax.tree.leaves, (batch, chunked, vm, one))):
            np.testing.assert_allclose(a[i], d, rtol=1e-12)
            np.testing.assert_allclose(b[i], d, rtol=1e-12)
            np.testing.assert_allclose(c[i], d, rtol=1e-12)


def test_per_joint_gains_batch():
    sim = book(ja.classical_pd, duration=0.3)
    g = ja.Gains(kp=jnp.array([[100.0, 400.0], [900.0, 100.0]]), kv=jnp.array([[20.0, 40.0], [60.0, 20.0]]))
    b = ja.evaluate_batch(sim, g)
    one = ja.evaluate(sim, ja.Gains(kp=jnp.array([900.0, 100.0]), kv=jnp.array([60.0, 20.0])))
    np.testing.assert_allclose(b.ise[1], one.ise, rtol=1e-12)


def test_float32_agrees_with_float64():
    g = ja.Gains(2500.0, 100.0, 1000.0)
    s32 = ja.evaluate(book(ja.classical_pid, u_max=35.0, dtype="float32"), g)
    s64 = ja.evaluate(book(ja.classical_pid, u_max=35.0), g)
    assert s32.ise.dtype == jnp.float32 and s64.ise.dtype == jnp.float64
    np.testing.assert_allclose(s32.ise, s64.ise, rtol=1e-3)
    np.testing.assert_allclose(s32.max_abs_error, s64.max_abs_error, rtol=1e-3)


def test_unstable_gains_diverge_to_finite_flagged_results():
    sim = book(ja.classical_pid, duration=1.0)
    s = ja.evaluate(sim, ja.Gains(kp=100.0, kv=-30.0, ki=0.0))  # negative damping
    assert bool(s.diverged) and 0 < float(s.diverged_at) < 1.0
    assert all(np.all(np.isfinite(np.asarray(x))) for x in (s.ise, s.itae, s.effort, s.max_abs_error))
    stable = ja.evaluate(sim, ja.Gains(100.0, 20.0, 0.0))
    assert not bool(stable.diverged) and np.isinf(float(stable.diverged_at))
    assert float(np.sum(s.ise)) > 1e3 * float(np.sum(stable.ise))


def test_digital_control_holds_the_input_over_the_sample_period():
    sim = book(ja.pd_computed_torque, control_period=5e-3, duration=0.5)
    tr = ja.rollout(sim, ja.Gains(100.0, 20.0))
    u = np.asarray(tr.u_cmd).reshape(100, 5, 2)
    np.testing.assert_array_equal(u, np.repeat(u[:, :1], 5, axis=1))
    assert not np.allclose(u[1:, 0], u[:-1, 0])


def test_digital_computed_torque_degrades_with_sample_period():
    errs = []
    for T in (1e-3, 5e-3, 20e-3, 50e-3):
        sim = ja.Simulation(ja.pd_computed_torque, control_period=T, duration=4.0, dtype="float64")
        errs.append(float(np.sum(ja.evaluate(sim, ja.Gains.critical(10.0)).ise)))
    assert errs == sorted(errs)
    assert errs[-1] > 100 * errs[0]


def test_digital_pid_approaches_classical_pid_at_short_periods():
    """alpha = 1, small T: the bilinear law and forward-Euler PID describe the same controller."""
    g = ja.Gains(400.0, 40.0, 200.0)
    cont = ja.evaluate(book(ja.classical_pid, duration=2.0), g)
    dig = ja.evaluate(book(ja.digital_pid(N=100.0), duration=2.0), g)
    np.testing.assert_allclose(dig.ise, cont.ise, rtol=0.05)


def test_position_only_matches_measured_rate_law_closely():
    g = ja.Gains(100.0, 20.0)
    full = ja.evaluate(book(ja.pd_computed_torque, control_period=5e-3, duration=2.0), g)
    est = ja.evaluate(book(ja.position_only(ja.pd_computed_torque, 0.1), control_period=5e-3, duration=2.0), g)
    np.testing.assert_allclose(est.ise, full.ise, rtol=0.2)
    assert not np.allclose(est.ise, full.ise, rtol=1e-6)


def test_start_on_trajectory_by_default():
    tr = ja.rollout(ja.Simulation(ja.classical_pd, duration=0.01, dtype="float64"), ja.Gains())
    np.testing.assert_allclose(tr.q[0], [0.0, 0.1])
    np.testing.assert_allclose(tr.qdot[0], [0.1 * np.pi, 0.0], atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=-1e-3), "dt"),
        (dict(duration=0.0), "duration"),
        (dict(control_period=2.5e-3), "control_period"),
        (dict(control_period=3e-3), "duration"),
        (dict(u_max=0.0), "u_max"),
        (dict(u_max=-35.0), "u_max"),
        (dict(u_max=float("nan")), "u_max"),
        (dict(u_max=(35.0, 35.0, 35.0)), "u_max"),
        (dict(x0=(0.1, 0.0)), "x0"),
        (dict(x0=(float("nan"), 0, 0, 0)), "x0"),
        (dict(tau_d=float("nan")), "tau_d"),
        (dict(saturation="soft"), "saturation"),
        (dict(dtype="float16"), "dtype"),
    ],
)
def test_bad_simulation_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ja.Simulation(ja.classical_pd, **kwargs)


@pytest.mark.parametrize(
    "gains, match",
    [
        (ja.Gains(kp=(1.0, 2.0, 3.0)), "gains.kp"),
        (ja.Gains(kv=np.ones((2, 2))), "gains.kv"),
    ],
)
def test_bad_gains(gains, match):
    with pytest.raises(ValueError, match=match):
        ja.evaluate(ja.Simulation(ja.classical_pd, duration=0.01), gains)


def test_nan_gains_rejected():
    with pytest.raises(ValueError, match="ki"):
        ja.Gains(ki=float("nan"))


def test_fields_summaries_equal_the_full_summaries_fields():
    """evaluate_batch(fields=...) computes only the statistics asked for, each equal bit for bit to the
    full summary's; the others are None; an unknown name is refused by name."""
    sim = ja.book_simulation(ja.classical_pid, u_max=35.0, duration=0.3,
                             sensor=ja.Sensor(quantum=1e-4, noise_std=1e-4, delay=1))
    g = ja.Gains(jnp.linspace(500.0, 9000.0, 6), jnp.linspace(20.0, 300.0, 6), jnp.full(6, 800.0))
    full = ja.evaluate_batch(sim, g, chunk_size=4)
    for fields in (("ise",), ("torque_variation", "ise", "chatter"), ("diverged_at", "peak_applied")):
        part = ja.evaluate_batch(sim, g, chunk_size=4, fields=fields)
        for f in ja.Summary._fields:
            if f in fields:
                np.testing.assert_array_equal(np.asarray(getattr(part, f)), np.asarray(getattr(full, f)))
            else:
                assert getattr(part, f) is None
    assert ja.evaluate_batch(sim, g, fields="ise").effort is None
    for bad in (("isee",), ()):
        with pytest.raises(ValueError, match="fields must name Summary fields"):
            ja.evaluate_batch(sim, g, fields=bad)
