"""Sensors, actuator dynamics, deployability metrics and extra accumulators, against hand computation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja

T = 1e-3


def sim_with(controller=ja.classical_pd, **kw):
    kw.setdefault("duration", 0.3)
    kw.setdefault("dtype", "float64")
    return ja.book_simulation(controller, **kw)


GAINS = ja.Gains(625.0, 50.0)


def test_quantisation_is_the_rounded_position():
    q = 2 * np.pi / 4096
    tr = ja.rollout(sim_with(sensor=ja.Sensor(quantum=q)), GAINS)
    np.testing.assert_allclose(tr.q_measured, q * np.round(np.asarray(tr.q) / q), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(tr.qdot_measured, tr.qdot)  # the rate is measured, not quantised
    assert not np.allclose(tr.q_measured, tr.q)
    # straight-through: the value is quantised, the derivative is 1
    assert float(jax.grad(lambda x: ja.sensors.quantise(x, 0.1))(0.123)) == 1.0


def test_quantum_zero_is_exact_and_stacks_with_a_quantised_sensor():
    q = 2 * np.pi / 4096
    exact = ja.rollout(sim_with(), GAINS)
    zero = ja.rollout(sim_with(sensor=ja.Sensor(quantum=0.0)), GAINS)
    np.testing.assert_array_equal(zero.q_measured, exact.q_measured)
    np.testing.assert_array_equal(zero.summary.ise, exact.summary.ise)
    coarse = ja.evaluate(sim_with(sensor=ja.Sensor(quantum=q)), GAINS)
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(a) for a in x]),
                           sim_with(sensor=ja.Sensor(quantum=0.0)), sim_with(sensor=ja.Sensor(quantum=q)))
    both = jax.vmap(lambda sim: ja.evaluate(sim, GAINS))(stacked)
    np.testing.assert_allclose(both.ise[0], exact.summary.ise, rtol=1e-12)
    np.testing.assert_allclose(both.ise[1], coarse.ise, rtol=1e-12)
    assert float(jax.grad(lambda x: ja.sensors.quantise(x, 0.0))(0.123)) == 1.0


@pytest.mark.parametrize("substeps", [1, 2])
def test_delay_shifts_the_measurement_by_whole_samples(substeps):
    d = 3
    sim = sim_with(sensor=ja.Sensor(delay=d), dt=T / substeps, control_period=T)
    tr = ja.rollout(sim, GAINS)
    q_at_samples = np.asarray(tr.q)[::substeps]  # the true q at each control sample
    seen = np.asarray(tr.q_measured)[::substeps]
    np.testing.assert_array_equal(seen[d:], q_at_samples[:-d])
    np.testing.assert_array_equal(seen[:d], np.broadcast_to(q_at_samples[0], seen[:d].shape))  # rested at x0
    np.testing.assert_array_equal(np.asarray(tr.qdot_measured)[::substeps][d:], np.asarray(tr.qdot)[::substeps][:-d])


def test_delay_can_be_traced_and_vmapped():
    def cost(d):
        sim = sim_with(sensor=ja.Sensor(delay=d, max_delay=4))
        return jnp.sum(ja.evaluate(sim, GAINS).ise)

    batched = jax.vmap(cost)(jnp.arange(5))
    for d in range(5):
        one = jnp.sum(ja.evaluate(sim_with(sensor=ja.Sensor(delay=d)), GAINS).ise)
        np.testing.assert_allclose(batched[d], one, rtol=1e-12)


def test_noise_is_reproducible_per_key_and_independent_across_keys():
    sensor = ja.Sensor(noise_std=1e-3, rate_noise_std=1e-2)
    a = ja.rollout(sim_with(sensor=sensor, key=jax.random.PRNGKey(1)), GAINS)
    b = ja.rollout(sim_with(sensor=sensor, key=jax.random.PRNGKey(1)), GAINS)
    c = ja.rollout(sim_with(sensor=sensor, key=jax.random.PRNGKey(2)), GAINS)
    np.testing.assert_array_equal(a.q_measured, b.q_measured)
    noise_a = np.asarray(a.q_measured) - np.asarray(a.q)
    noise_c = np.asarray(c.q_measured) - np.asarray(c.q)
    assert np.abs(np.corrcoef(noise_a.ravel(), noise_c.ravel())[0, 1]) < 0.1
    assert 0.9e-3 < noise_a.std() < 1.1e-3  # 600 draws: std within 10 %
    rate = np.asarray(a.qdot_measured) - np.asarray(a.qdot)
    assert 0.9e-2 < rate.std() < 1.1e-2
    # vmap over keys equals one run per key
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    batched = jax.vmap(lambda k: ja.evaluate(sim_with(sensor=sensor, key=k), GAINS).ise)(keys)
    for i in range(3):
        np.testing.assert_allclose(batched[i], ja.evaluate(sim_with(sensor=sensor, key=keys[i]), GAINS).ise,
                                   rtol=1e-12)


def test_gradient_through_a_noisy_delayed_rollout_equals_finite_differences():
    sim = sim_with(sensor=ja.Sensor(noise_std=2e-3, delay=1), key=jax.random.PRNGKey(3), duration=0.4)

    def cost(x):
        return jnp.sum(ja.evaluate(sim, ja.Gains(kp=x[0], kv=x[1])).ise)

    x = jnp.array([625.0, 50.0])
    g = jax.grad(cost)(x)
    fwd = jax.jacfwd(cost)(x)
    h = jnp.array([1e-3, 1e-4])
    fd = np.array([(cost(x.at[i].add(h[i])) - cost(x.at[i].add(-h[i]))) / (2 * h[i]) for i in range(2)])
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, fd, rtol=1e-6)
    np.testing.assert_allclose(fwd, g, rtol=1e-10)


def test_rate_from_differences_matches_its_recursion_and_position_only():
    p = 0.4
    sim = sim_with(sensor=ja.Sensor(quantum=1e-3, velocity="difference", rate_pole=p))
    tr = ja.rollout(sim, GAINS)
    qm, v = np.asarray(tr.q_measured), np.asarray(tr.qdot_measured)
    expect = np.zeros_like(v)
    prev_q, prev_v = qm[0], np.zeros(2)  # x0 at rest
    for k in range(len(qm)):
        prev_v = p * prev_v + (1 - p) * (qm[k] - prev_q) / T
        prev_q = qm[k]
        expect[k] = prev_v
    np.testing.assert_allclose(v, expect, rtol=1e-10, atol=1e-10)
    # the same estimator as the position_only wrapper of the digital module
    a = ja.rollout(sim_with(sensor=ja.Sensor(velocity="difference", rate_pole=p)), GAINS)
    b = ja.rollout(sim_with(ja.position_only(ja.classical_pd, p)), GAINS)
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-12)


def test_rate_limit_and_lag_follow_their_equations():
    R, tau, dt = 2000.0, 5e-3, 2.5e-4
    sim = sim_with(actuator=ja.Actuator(rate_limit=R, time_constant=tau), u_max=35.0, dt=dt, control_period=T)
    tr = ja.rollout(sim, GAINS)
    u_sat = np.clip(np.asarray(tr.u_cmd), -35, 35)
    u = u_sat[0].copy()
    applied = np.zeros_like(u_sat)
    for j in range(len(u_sat)):
        r = u + np.clip(u_sat[j] - u, -R * dt, R * dt)
        x = dt / tau
        applied[j] = r + (u - r) * (1 - np.exp(-x)) / x
        u = r + (u - r) * np.exp(-x)
    np.testing.assert_allclose(tr.u_applied, applied, rtol=1e-10, atol=1e-10)
    only_rate = ja.rollout(sim_with(actuator=ja.Actuator(rate_limit=R), u_max=35.0), GAINS)
    assert np.max(np.abs(np.diff(np.asarray(only_rate.u_applied), axis=0))) <= R * T * (1 + 1e-9)


def test_deployability_metrics_equal_a_numpy_computation_from_the_trace():
    # the chattering gains of the old default tuner, on the limit, over 0.3 s
    sim = sim_with(ja.classical_pid, u_max=35.0, dt=5e-4, control_period=T)
    tr = ja.rollout(sim, ja.Gains(4323.4, 468.61, 2957.0))
    s = tr.summary
    u, uc = np.asarray(tr.u_applied), np.asarray(tr.u_cmd)
    du = np.abs(np.diff(u, axis=0))
    np.testing.assert_allclose(s.torque_variation, du.sum(0) / 0.3, rtol=1e-10)
    np.testing.assert_allclose(s.saturated_fraction, np.mean(np.abs(uc) >= 35.0, axis=0), rtol=1e-10)
    np.testing.assert_allclose(s.chatter, np.sum(du > 17.5, axis=0) / 300, rtol=1e-12)
    assert np.max(np.asarray(s.chatter)) > 0.5  # joint 2 chatters at the Nyquist rate
    book = ja.evaluate(sim, ja.Gains(2500.0, 100.0, 1000.0))
    assert np.all(np.asarray(book.chatter) < 0.01)
    # batched evaluation returns the same metrics per rollout
    batch = ja.evaluate_batch(sim, ja.Gains(jnp.array([4323.4, 2500.0]), jnp.array([468.61, 100.0]),
                                            jnp.array([2957.0, 1000.0])))
    np.testing.assert_allclose(batch.chatter[0], s.chatter, rtol=1e-12)
    np.testing.assert_allclose(batch.torque_variation[1], book.torque_variation, rtol=1e-9)


def test_extra_accumulator_without_editing_the_loop():
    peak_rate = ja.Accumulator(
        init=lambda n, dtype: (jnp.zeros(n, dtype), jnp.zeros(n, dtype)),
        update=lambda v, s: (jnp.maximum(v[0], jnp.abs(s.qdot)), v[1] + s.dt * jnp.abs(s.u_applied)),
        finish=lambda v, sim: (v[0], v[1] / sim.duration),
    )
    sim = sim_with(accumulators={"rate_and_mean_torque": peak_rate})
    tr = ja.rollout(sim, GAINS)
    peak, mean_u = tr.summary.extra["rate_and_mean_torque"]
    np.testing.assert_allclose(peak, np.max(np.abs(np.asarray(tr.qdot)), 0), rtol=1e-12)
    np.testing.assert_allclose(mean_u, np.mean(np.abs(np.asarray(tr.u_applied)), 0), rtol=1e-10)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: ja.Sensor(delay=1.5), "sensor.delay"),
        (lambda: ja.Sensor(delay=-1), "sensor.delay"),
        (lambda: ja.Sensor(noise_std=-1e-3), "sensor.noise_std"),
        (lambda: ja.Sensor(quantum=-1e-3), "sensor.quantum"),
        (lambda: ja.Sensor(velocity="tacho"), "sensor.velocity"),
        (lambda: ja.Sensor(rate_pole=1.0), "sensor.rate_pole"),
        (lambda: ja.Sensor(delay=3, max_delay=2), "sensor.delay"),
        (lambda: ja.Actuator(rate_limit=0.0), "actuator.rate_limit"),
        (lambda: ja.Actuator(time_constant=-1.0), "actuator.time_constant"),
        (lambda: sim_with(control_period=1.5e-3), "control_period"),
        (lambda: sim_with(sensor=ja.Sensor(noise_std=[1e-3, 1e-3, 1e-3])), "sensor.noise_std"),
        (lambda: sim_with(chatter_jump=0.0), "chatter_jump"),
    ],
)
def test_bad_sensor_and_actuator_settings_name_the_parameter(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("field, value", [("accumulators", {"x": 1}), ("sensor", 0.1), ("actuator", "fast")])
def test_wrong_types_for_the_loop_parts_are_type_errors(field, value):
    with pytest.raises(TypeError, match=field):
        sim_with(**{field: value})
