"""Law parameters as pytrees: a law with its own parameters, wrappers' continuous parameters,
vmapping over them, and tuning them through the tuner's parameter space."""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxarm as ja
from tuning import costs
from tuning.params import Leaf, ParamSpace, from_params, gain_space, to_params
from tuning.problem import objective

TARGET = jnp.array([1.0, 0.5])
WINDUP_GAINS = ja.Gains(400.0, 40.0, 1000.0)


class Modal(NamedTuple):
    """Per-joint natural frequency and damping ratio: tau = J (wn^2 e + 2 zeta wn e')."""

    wn: Any
    zeta: Any


def _modal_step(p, state, plant, obs, ref, dt):
    e, edot = ref.q - obs.q, ref.qdot - obs.qdot
    J = plant.nominal_inertia()
    return J * (p.wn**2 * e + 2 * p.zeta * p.wn * edot), state


MODAL = ja.Controller(lambda n, dtype: (), _modal_step, "modal_pd", params=Modal(10.0, 0.7))


def _sim(law, **kw):
    return ja.book_simulation(law, duration=1.0, **kw)


def test_a_law_with_its_own_parameter_pytree_runs_and_vmaps():
    sim = _sim(MODAL)
    wn = jnp.array([10.0, 20.0, 40.0])
    batch = ja.evaluate_batch(sim, Modal(wn, 0.8))
    one = [ja.evaluate(sim, Modal(float(w), 0.8)).ise for w in wn]
    np.testing.assert_allclose(batch.ise, np.stack(one), rtol=1e-5)
    assert np.all(np.diff(np.sum(np.asarray(batch.ise), axis=1)) < 0)  # stiffer tracks better
    # the law's parameters are checked against the law's own template
    with pytest.raises(TypeError, match="gains must be a jaxarm Modal"):
        ja.evaluate(sim, ja.Gains(100.0, 20.0))
    with pytest.raises(ValueError, match=r"gains\.wn must be finite"):
        ja.evaluate(sim, Modal(jnp.nan, 0.7))


def test_a_law_with_its_own_parameters_is_tuned_by_gradients():
    """The tuner's parameter space from the law's template: log for wn, logistic for zeta in (0.05, 2)."""
    sim = _sim(MODAL)
    space = ParamSpace(Modal(10.0, 0.7), (Leaf("wn", "log"), Leaf("zeta", "logistic", 0.05, 2.0)), 2, False)
    theta0 = jnp.asarray(from_params(Modal(10.0, 0.7), space), jnp.float32)
    np.testing.assert_allclose(to_params(theta0, space).zeta, 0.7, rtol=1e-6)
    f = jax.jit(objective(sim, space, costs.CostSpec("mse")))
    opt = optax.adam(0.1)
    theta, state = theta0, opt.init(theta0)
    grad = jax.jit(jax.grad(f))
    for _ in range(25):
        updates, state = opt.update(grad(theta), state)
        theta = optax.apply_updates(theta, updates)
    p = to_params(theta, space)
    assert float(f(theta)) < 0.2 * float(f(theta0))
    assert float(p.wn) > 10.0 and 0.05 < float(p.zeta) < 2.0


def _windup_sim(law):
    return ja.Simulation(law, trajectory=ja.SetPoint(TARGET, (0.0, 0.0)), x0=jnp.zeros(4), duration=3.0, u_max=35.0)


def test_wrapper_parameters_are_leaves_defaulting_to_the_built_value():
    law = ja.back_calculation(ja.classical_pid, 0.05)
    sim = _windup_sim(law)
    plain = ja.evaluate(sim, WINDUP_GAINS)
    same = ja.evaluate(sim, ja.BackCalculation(WINDUP_GAINS, 0.05))
    np.testing.assert_array_equal(plain.ise, same.ise)
    tts = jnp.array([0.005, 0.05, 0.5])
    batch = ja.evaluate_batch(sim, ja.BackCalculation(WINDUP_GAINS, tts))
    for k, tt in enumerate(tts):
        np.testing.assert_allclose(batch.ise[k], ja.evaluate(sim, ja.BackCalculation(WINDUP_GAINS, float(tt))).ise,
                                   rtol=1e-5)
    assert len({float(np.sum(batch.ise[k])) for k in range(3)}) == 3  # the tracking time matters on this step
    with pytest.raises(ValueError, match="tracking_time must be in"):
        ja.BackCalculation(WINDUP_GAINS, -1.0)
    with pytest.raises(ValueError, match=r"alpha must be in \[0, 1\]"):
        ja.ObserverPolynomial(WINDUP_GAINS, 1.5)
    # the analysis finds the gains inside
    assert ja.gains_of(ja.BackCalculation(WINDUP_GAINS, 0.1)) is WINDUP_GAINS


def test_tuning_the_tracking_time_lowers_the_cost_on_the_textbook_windup_step():
    """Gains fixed at the windup case's; only T_t tuned (log scale), by gradient steps through the rollout."""
    law = ja.back_calculation(ja.classical_pid, 1.0)  # a slow tracking time: the integrator winds up
    sim = _windup_sim(law)
    template = ja.resolve_params(law, WINDUP_GAINS)
    space = gain_space(template, (), 2, False, extra=(Leaf("tracking_time", "log"),))
    assert space.size == 1
    theta0 = jnp.asarray(from_params(template, space), jnp.float32)
    f = jax.jit(objective(sim, space, costs.CostSpec("mse")))
    grad = jax.jit(jax.grad(f))
    opt = optax.adam(0.3)
    theta, state = theta0, opt.init(theta0)
    for _ in range(20):
        updates, state = opt.update(grad(theta), state)
        theta = optax.apply_updates(theta, updates)
    tuned = float(to_params(theta, space).tracking_time)
    assert float(f(theta)) < 0.8 * float(f(theta0))
    assert tuned < 1.0
    # and the gains stayed where they were
    np.testing.assert_allclose(to_params(theta, space).gains.kp, 400.0, rtol=1e-6)


def test_the_tuner_tunes_the_tracking_time_beside_the_gains(tmp_path):
    from tuning.config import PLAIN, TuneConfig
    from tuning.tuner import tune

    cfg = TuneConfig(antiwindup="back_calculation", also_tune=["tracking_time"], duration=1.0, iterations=3,
                     explore=4, starts=2, out=str(tmp_path), **PLAIN)
    r = tune(cfg, log=lambda _: None)
    assert set(r["tuned"]["law_params"]) == {"tracking_time"}
    assert r["initial"]["law_params"]["tracking_time"] == pytest.approx(0.05, rel=1e-6)
    assert r["tuned"]["cost"] <= r["initial"]["cost"]
    with pytest.raises(ValueError, match="also_tune 'tracking_time' needs antiwindup 'back_calculation'"):
        TuneConfig(also_tune=["tracking_time"]).validate()
