"""Torque saturation and the anti-windup wrappers, as mechanisms and on the textbook windup case."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja

TARGET = jnp.array([1.0, 0.5])
WINDUP_GAINS = ja.Gains(400.0, 40.0, 1000.0)


def step_sim(controller, duration=6.0, **kw):
    return ja.Simulation(
        controller, trajectory=ja.SetPoint(TARGET, (0.0, 0.0)), x0=jnp.zeros(4),
        duration=duration, u_max=35.0, dtype="float64", **kw,
    )


@pytest.mark.parametrize("law", [ja.classical_pd, ja.classical_pid, ja.pd_gravity, ja.pd_computed_torque,
                                 ja.pid_computed_torque, ja.acceleration_feedforward, ja.digital_pid()])
def test_saturation_never_exceeded(law):
    sim = ja.book_simulation(law, u_max=jnp.array([35.0, 20.0]), duration=1.0)
    tr = ja.rollout(sim, ja.Gains(2500.0, 100.0, 1000.0))
    assert np.all(np.abs(np.asarray(tr.u_applied)) <= np.array([35.0, 20.0]))
    assert np.any(np.abs(np.asarray(tr.u_cmd)) > np.array([35.0, 20.0]))  # it did saturate
    np.testing.assert_allclose(tr.summary.peak_applied, [35.0, 20.0])


def test_smooth_saturation_is_below_the_limit_and_differentiable():
    u = jnp.linspace(-200, 200, 101)
    s = ja.saturate(u, 35.0, "smooth")
    assert np.all(np.abs(np.asarray(s)) <= 35.0)
    assert float(ja.saturate(jnp.array(35.0), 35.0, "smooth")) < 35.0
    np.testing.assert_allclose(ja.saturate(jnp.array([0.7 * 35, -0.7 * 35]), 35.0, "smooth"), [24.5, -24.5], rtol=2e-3)
    slopes = jax.vmap(jax.grad(lambda x: ja.saturate(x, 35.0, "smooth")))(u)
    assert np.all(np.asarray(slopes) >= 0) and np.all(np.asarray(slopes) <= 1 + 1e-12)
    np.testing.assert_allclose(ja.saturate(u, jnp.inf, "smooth"), u)
    np.testing.assert_allclose(ja.saturate(jnp.array([0.1]), 35.0, "smooth"), [0.1], rtol=1e-5)


def test_surrogate_saturation_is_the_clip_with_the_smooth_derivative():
    u = jnp.linspace(-200.0, 200.0, 401, dtype=jnp.float64)
    lim = jnp.array(35.0, jnp.float64)
    np.testing.assert_array_equal(ja.saturate(u, lim, "surrogate"), jnp.clip(u, -35.0, 35.0))
    np.testing.assert_array_equal(ja.saturate(u, jnp.inf, "surrogate"), u)
    sat = lambda kind: lambda x, m: ja.saturate(x, m, kind)  # noqa: E731
    for arg in (0, 1):  # the smooth model's slope in u and in the limit, by reverse and forward mode
        smooth = jax.vmap(jax.grad(sat("smooth"), argnums=arg), (0, None))(u, lim)
        rev = jax.vmap(jax.grad(sat("surrogate"), argnums=arg), (0, None))(u, lim)
        fwd = jax.vmap(jax.jacfwd(sat("surrogate"), argnums=arg), (0, None))(u, lim)
        np.testing.assert_allclose(rev, smooth, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(fwd, smooth, rtol=1e-12, atol=1e-15)
    # at the limit the slope is about one half, where the clip's is 1 on one side and 0 on the other
    np.testing.assert_allclose(jax.grad(sat("surrogate"))(lim, lim), 0.5, atol=2e-3)
    np.testing.assert_allclose(jax.grad(sat("surrogate"))(jnp.float64(1e3), jnp.inf), 1.0)
    # in a rollout that saturates: the values are the hard model's, bit for bit
    sims = {k: ja.book_simulation(ja.classical_pid, u_max=35.0, duration=0.3, dtype="float64", saturation=k)
            for k in ("hard", "smooth", "surrogate")}
    gains = ja.Gains(jnp.float64(2500.0), jnp.float64(100.0), jnp.float64(1000.0))
    tr = {k: ja.rollout(s, gains) for k, s in sims.items()}
    assert np.any(np.abs(np.asarray(tr["hard"].u_cmd)) > 35.0)
    np.testing.assert_array_equal(tr["surrogate"].e, tr["hard"].e)
    np.testing.assert_array_equal(tr["surrogate"].summary.ise, tr["hard"].summary.ise)
    # and the derivative is near the smooth model's, away from the hard model's one-sided one
    d = {k: float(jax.grad(lambda kp: ja.rollout(s, ja.Gains(kp, gains.kv, gains.ki)).summary.ise.sum())(gains.kp))
         for k, s in sims.items()}
    assert np.isfinite(d["surrogate"])
    assert abs(d["surrogate"] - d["smooth"]) < abs(d["hard"] - d["smooth"]), d


def test_clamping_freezes_the_integrator_while_winding_up():
    tr = ja.rollout(step_sim(ja.clamping(ja.classical_pid), duration=1.0, control_period=1e-3), WINDUP_GAINS)
    eps, e, v = np.asarray(tr.ctrl_state.eps), np.asarray(tr.e), np.asarray(tr.u_cmd)
    winding = (np.abs(v[:-1]) >= 35.0) & (np.sign(e[:-1]) == np.sign(v[:-1]))
    assert winding.sum() > 100
    np.testing.assert_array_equal(eps[1:][winding], eps[:-1][winding])
    free = ~winding
    np.testing.assert_allclose(eps[1:][free], eps[:-1][free] + 1e-3 * e[:-1][free], rtol=1e-12, atol=1e-15)


def test_back_calculation_pulls_the_command_back_to_the_limit():
    Tt = 0.05
    plain = ja.rollout(step_sim(ja.classical_pid, duration=1.0), WINDUP_GAINS)
    bc = ja.rollout(step_sim(ja.back_calculation(ja.classical_pid, Tt), duration=1.0), WINDUP_GAINS)
    eps, e, v = np.asarray(bc.ctrl_state.eps), np.asarray(bc.e), np.asarray(bc.u_cmd)
    u = np.clip(v, -35, 35)
    np.testing.assert_allclose(eps[1:], eps[:-1] + 1e-3 * (e[:-1] + (u[:-1] - v[:-1]) / (1000.0 * Tt)),
                               rtol=1e-10, atol=1e-14)
    # the command's excess over the limit: joint 1's comes from the integral
    # and is cut tenfold; joint 2's is mostly kp e (kp 0.5 = 200 > 35), cut less
    assert bc.summary.excess[0] < 0.1 * plain.summary.excess[0]
    assert bc.summary.excess[1] < 0.8 * plain.summary.excess[1]


def test_observer_polynomial_alpha_one_is_unprotected():
    a = ja.evaluate(step_sim(ja.observer_polynomial(ja.classical_pid, 1.0), duration=1.0), WINDUP_GAINS)
    b = ja.evaluate(step_sim(ja.classical_pid, duration=1.0), WINDUP_GAINS)
    np.testing.assert_allclose(a.ise, b.ise, rtol=1e-12)


def overshoot_and_settling(tr, band=0.02):
    q, t = np.asarray(tr.q), np.asarray(tr.t)
    overshoot = np.max(q / np.asarray(TARGET), axis=0) - 1.0
    outside = np.any(np.abs(q - np.asarray(TARGET)) > band * np.abs(np.asarray(TARGET)), axis=1)
    last = np.nonzero(outside)[0]
    settle = np.inf if len(last) and last[-1] == len(t) - 1 else (t[last[-1] + 1] if len(last) else 0.0)
    return overshoot, settle


@pytest.mark.parametrize(
    "wrapped",
    [ja.clamping(ja.classical_pid), ja.back_calculation(ja.classical_pid, 0.05),
     ja.observer_polynomial(ja.classical_pid, 0.9)],
    ids=["clamping", "back_calculation", "observer_polynomial"],
)
def test_antiwindup_cuts_overshoot_and_settling_on_a_saturating_step(wrapped):
    o0, ts0 = overshoot_and_settling(ja.rollout(step_sim(ja.classical_pid), WINDUP_GAINS))
    o1, ts1 = overshoot_and_settling(ja.rollout(step_sim(wrapped), WINDUP_GAINS))
    assert np.all(o1 < 0.5 * o0), (o0, o1)
    assert ts1 < 3.0 and (np.isinf(ts0) or ts1 < 0.5 * ts0), (ts0, ts1)


def test_digital_pid_observer_polynomial_cuts_windup():
    sim = lambda a: step_sim(ja.digital_pid(alpha=a), control_period=5e-3)
    o0, ts0 = overshoot_and_settling(ja.rollout(sim(1.0), WINDUP_GAINS))
    o1, ts1 = overshoot_and_settling(ja.rollout(sim(0.9), WINDUP_GAINS))
    assert np.all(o1 < 0.5 * o0), (o0, o1)
    assert ts1 < ts0


def test_antiwindup_needs_an_integrator():
    with pytest.raises(ValueError, match="integrating"):
        ja.clamping(ja.classical_pd)
    with pytest.raises(ValueError, match="alpha"):
        ja.observer_polynomial(ja.classical_pid, 1.5)
    with pytest.raises(ValueError, match="tracking_time"):
        ja.back_calculation(ja.classical_pid, 0.0)
    with pytest.raises(ValueError, match="antiwindup must be one of"):
        ja.with_antiwindup(ja.classical_pid, "magic")
