"""Coulomb friction with stiction (jaxarm.plants.stiction) against MuJoCo's frictionloss constraint, which it models:
the accelerations at random states (sliding and sticking), the default compliance, a closed-loop run, and the
properties of the law itself (inverse dynamics inverts it, it holds a joint up to fc, gradients are finite
differences)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jaxarm import models

from experiments import arm_logs


def _arm(name):
    import jax

    jax.config.update("jax_enable_x64", True)
    nominal = models.bundled(name, **({"quiet": True} if name == "puma560" else {}))
    return dataclasses.replace(arm_logs.true_arm(nominal, seed=0, coulomb=0.5).arm, fc_model="stiction")


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_the_accelerations_are_mujocos_at_random_states(name):
    """At 300 states (velocities from 1e-5 to 1 rad/s, so joints stick and slide, torques from 0.1 to 10 N m) the
    forward dynamics equals MuJoCo's constrained qacc, and its default compliance MuJoCo's efc_R."""
    mujoco = pytest.importorskip("mujoco")
    import jax
    import jax.numpy as jnp

    from jaxarm.plants import to_mjcf

    arm = _arm(name)
    n = arm.n_joints
    m = mujoco.MjModel.from_xml_string(to_mjcf(arm, timestep=1e-3))
    d = mujoco.MjData(m)
    fd = jax.jit(arm.forward_dynamics)
    rng = np.random.default_rng(0)
    worst, sticking = 0.0, 0
    for _ in range(300):
        d.qpos[:] = np.asarray(arm_logs.HOME[name]) + rng.normal(size=n) * 0.5
        d.qvel[:] = rng.normal(size=n) * 10 ** rng.uniform(-5, 0)
        d.qfrc_applied[:] = rng.normal(size=n) * 10 ** rng.uniform(-1, 1)
        mujoco.mj_forward(m, d)
        a = np.asarray(fd(jnp.asarray(d.qpos), jnp.asarray(d.qvel), jnp.asarray(d.qfrc_applied)))
        worst = max(worst, np.max(np.abs(a - d.qacc)) / max(1.0, np.max(np.abs(d.qacc))))
        sticking += int(np.sum(d.efc_state[:n] == mujoco.mjtConstraintState.mjCNSTRSTATE_QUADRATIC))
    assert worst < 1e-10, worst  # measured: 2.6e-15 (PUMA), 4.8e-15 (Panda)
    assert sticking > 50  # the band where a joint sticks was visited, not only sliding
    np.testing.assert_allclose(np.asarray(arm.compliance()), d.efc_R[:n], rtol=1e-12)


@pytest.mark.parametrize("name", ["puma560", "panda"])
def test_a_closed_loop_run_is_mujocos(name):
    """MuJoCo's RK4 with frictionloss under a PD law's held torques, replayed by jaxarm's rollout: the same motion
    to rounding, where the smooth fc tanh(q'/0.01) misses it by millimetres of radian."""
    pytest.importorskip("mujoco")
    import jax.numpy as jnp

    import jaxarm as ja
    from jaxarm.identify.fit import NO_REFERENCE, REPLAY

    arm = _arm(name)
    n, T = arm.n_joints, 1e-3
    q_d, qd_d = arm_logs.reference(n, arm_logs.HOME[name], 0.4, T, seed=3, amplitude=0.3)
    q, tau = arm_logs.run(arm_logs.Truth(arm, None), q_d, qd_d, T, carried=False)

    def replay(plant):
        sim = ja.Simulation(REPLAY, plant=plant, trajectory=NO_REFERENCE, x0=np.concatenate([q_d[0], qd_d[0]]), dt=T,
                            duration=len(q) * T, control_period=T, dtype="float64")
        return np.max(np.abs(np.asarray(ja.rollout(sim, jnp.asarray(tau)).q) - q))

    assert replay(arm.resolved()) < 1e-11  # measured: 3.9e-16 (PUMA), 8.9e-16 rad (Panda) over 0.5 s
    assert replay(dataclasses.replace(arm, fc_model="tanh")) > 1e-3  # measured: 3.3e-3, 5.5e-3 rad


def test_the_law_holds_a_joint_inverts_and_differentiates():
    """Inverse dynamics inverts forward dynamics, sliding or sticking; a torque below fc on a joint at rest is held
    (its acceleration only the constraint's softness), one above it slides; d q''/d fc is its finite difference."""
    import jax
    import jax.numpy as jnp

    arm = _arm("puma560")
    forward = jax.jit(lambda p, *x: p.forward_dynamics(*x))
    q = jnp.asarray(arm_logs.HOME["puma560"]) + 0.2
    rng = np.random.default_rng(1)
    for scale in (1e-4, 1e-2, 1.0):
        qd = jnp.asarray(rng.normal(size=6) * scale)
        u = jnp.asarray(rng.normal(size=6) * 3)
        a = forward(arm, q, qd, u)
        np.testing.assert_allclose(np.asarray(jax.jit(arm.inverse_dynamics)(q, qd, a)), np.asarray(u), atol=1e-10)
    rest = jnp.zeros(6)
    g = jax.jit(arm.gravity)(q)
    fc = np.asarray(arm.fc)
    held = forward(arm, q, rest, g + 0.5 * jnp.asarray(fc) * jnp.eye(6)[0])
    slid = forward(arm, q, rest, g + 2.0 * jnp.asarray(fc) * jnp.eye(6)[0])
    free = jax.jit(dataclasses.replace(arm, fc=None).forward_dynamics)(q, rest, g + 0.5 * jnp.asarray(fc) * jnp.eye(6)[0])
    assert abs(float(held[0])) < 0.2 * abs(float(free[0]))  # held: the soft constraint lets 1 - 0.9 of it through
    assert abs(float(slid[0])) > abs(float(free[0]))

    qd = jnp.asarray(rng.normal(size=6) * 0.3)
    u = jnp.asarray(rng.normal(size=6) * 3)

    @jax.jit
    def acc(f):
        return dataclasses.replace(arm, fc=f).forward_dynamics(q, qd, u)

    J = np.asarray(jax.jit(jax.jacfwd(acc))(jnp.asarray(fc)))
    h = 1e-6
    fdiff = np.stack([(np.asarray(acc(jnp.asarray(fc + h * e))) - np.asarray(acc(jnp.asarray(fc - h * e)))) / (2 * h)
                      for e in np.eye(6)], 1)
    np.testing.assert_allclose(J, fdiff, atol=1e-6)
    # the law holds |fc|: a fit in linear coordinates that passes through a negative value sees the same friction
    # (clip's bounds crossed would make it a constant torque, a trap the PUMA's fit fell into at fc1 = -0.06)
    flip = jnp.asarray(fc) * jnp.asarray([-1.0, 1, -1, 1, 1, -1])
    np.testing.assert_array_equal(np.asarray(acc(flip)), np.asarray(acc(jnp.asarray(fc))))
    from jaxarm.plants import stiction

    z = jnp.asarray(rng.normal(size=6))
    np.testing.assert_array_equal(np.asarray(stiction.torque(qd, z, flip, stiction.RATE, arm.compliance())),
                                  np.asarray(stiction.torque(qd, z, jnp.asarray(fc), stiction.RATE, arm.compliance())))


def test_the_command_lines_offer_the_models_that_exist():
    from jaxarm.plants import stiction
    from tuning.identify import build_parser
    from tuning.options import BY_NAME

    assert tuple(BY_NAME["coulomb_model"].choices) == stiction.MODELS
    action = next(a for a in build_parser()._actions if a.dest == "coulomb_model")
    assert tuple(action.choices) == stiction.MODELS  # the parser stays free of JAX at import, so it spells them


def test_a_friction_model_that_does_not_exist_is_refused():
    with pytest.raises(ValueError, match=r"fc_model must be one of \('tanh', 'stiction'\)"):
        dataclasses.replace(_arm("puma560"), fc_model="dahl")
    with pytest.raises(ValueError, match=r"fc_compliance must be in \(0, inf\)"):
        dataclasses.replace(_arm("puma560"), fc_compliance=np.zeros(6))


def test_the_tuner_builds_each_scenarios_plant_with_its_own_compliance():
    """coulomb_model = "stiction": every scenario's plant carries R from its own M(0) (a payload changes it, as
    MuJoCo's model of the loaded arm would), computed once where the plant is built; tanh leaves R unset; the
    book's arm refuses the option."""
    import jax.numpy as jnp

    from jaxarm.plants import stiction
    from tuning import scenarios
    from tuning.build import build_plant
    from tuning.config import TuneConfig

    cfg = TuneConfig(arm="puma560", fc=(0.3,) * 6, coulomb_model="stiction", payload=0.5)
    plant = build_plant(cfg)
    assert plant.fc_model == "stiction" and plant.fc_compliance is not None
    expect = stiction.default_compliance(plant.mass_matrix(jnp.zeros(6)))
    np.testing.assert_allclose(plant.fc_compliance, expect, rtol=1e-14)
    scen = scenarios.build(cfg, "hard")
    loaded = [sim.plant for name, sim in zip(scen.names, scen.sims) if "payload" in name]
    assert loaded and all(float(jnp.max(jnp.abs(p.fc_compliance - plant.fc_compliance))) > 0 for p in loaded)
    for p in loaded:
        np.testing.assert_allclose(p.fc_compliance, stiction.default_compliance(p.mass_matrix(jnp.zeros(6))),
                                   rtol=1e-14)
    assert build_plant(TuneConfig(arm="puma560", fc=(0.3,) * 6)).fc_compliance is None
    with pytest.raises(ValueError, match="coulomb_model"):
        TuneConfig(coulomb_model="stiction").validate()


def test_the_solutions_derivatives_are_its_finite_differences():
    """stiction.solve differentiates as its solution does (the implicit function theorem), not through the Newton
    passes: every input's forward and reverse derivatives, with joints sliding and sticking (two of six held, one
    sliding at 1e-4 rad/s), equal central differences; the mass matrix's along a symmetric direction (the law reads
    M as symmetric)."""
    import jax
    import jax.numpy as jnp

    from jaxarm.plants import stiction

    arm = _arm("puma560")
    rng = np.random.default_rng(1)
    M = arm.mass_matrix(jnp.asarray(rng.normal(size=6) * 0.5))
    R = stiction.default_compliance(M)
    fc = jnp.asarray([0.5, 0.5, 0.5, 5.0, 5.0, 0.3])
    qd = jnp.asarray([0.3, -0.2, 1e-4, 0.0, -1e-5, 0.1])
    rhs = jnp.asarray(rng.normal(size=6) * 3)
    args = [M, rhs, qd, fc, jnp.asarray(stiction.RATE), R]
    a = stiction.solve(*args)
    stick = np.abs(np.asarray(a + stiction.RATE * qd)) < np.asarray(R * fc)
    assert stick.tolist() == [False, False, False, True, True, False]
    E = rng.normal(size=(6, 6))
    directions = [jnp.asarray(E + E.T)] + [jnp.asarray(rng.normal(size=np.shape(x))) for x in args[1:]]
    for i, d in enumerate(directions):
        def along(t):
            return stiction.solve(*[x + t * d if j == i else x for j, x in enumerate(args)])

        forward = np.asarray(jax.jvp(along, (0.0,), (1.0,))[1])
        reverse = np.asarray(jax.jacrev(along)(0.0))
        h = 1e-6 / max(1.0, float(jnp.max(jnp.abs(d))))
        central = (np.asarray(along(h)) - np.asarray(along(-h))) / (2 * h)
        scale = max(np.max(np.abs(central)), 1.0)
        assert np.max(np.abs(forward - central)) < 1e-6 * scale, (i, forward, central)
        np.testing.assert_allclose(reverse, forward, rtol=1e-12, atol=1e-12 * scale)
