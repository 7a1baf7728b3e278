"""Gradients of a tracking cost through the rollout against central finite differences (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja


def make_cost(sim):
    def cost(theta):
        g = ja.Gains(kp=theta[0], kv=theta[1], ki=theta[2])
        return jnp.sum(ja.evaluate(sim, g).ise)

    return cost


def central_difference(f, x, rel=1e-5):
    out = np.zeros_like(x)
    for i in range(len(x)):
        h = rel * abs(x[i])
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        out[i] = (f(jnp.asarray(xp)) - f(jnp.asarray(xm))) / (2 * h)
    return out


SIMS = {
    "pid_free": lambda: ja.book_simulation(ja.classical_pid, duration=0.6, dtype="float64"),
    "pid_smooth_sat": lambda: ja.book_simulation(ja.classical_pid, u_max=35.0, saturation="smooth",
                                                 duration=0.6, dtype="float64"),
    "pid_ct_digital": lambda: ja.book_simulation(ja.pid_computed_torque, control_period=5e-3, duration=0.6,
                                                 tau_d=1.0, dtype="float64"),
}


@pytest.mark.parametrize("name", sorted(SIMS))
def test_grad_and_jvp_match_finite_differences(name):
    cost = make_cost(SIMS[name]())
    theta = np.array([2500.0, 100.0, 1000.0]) if "ct" not in name else np.array([100.0, 20.0, 500.0])
    fd = central_difference(cost, theta)
    g = np.asarray(jax.grad(cost)(jnp.asarray(theta)))
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-12 * np.abs(fd).max())
    basis = np.eye(3)
    fwd = np.array([jax.jvp(cost, (jnp.asarray(theta),), (jnp.asarray(v),))[1] for v in basis])
    np.testing.assert_allclose(fwd, fd, rtol=1e-5, atol=1e-12 * np.abs(fd).max())
    assert np.all(fd != 0)


def test_per_joint_gradient_and_arm_parameters():
    sim = ja.book_simulation(ja.pd_gravity, duration=0.4, dtype="float64")

    def cost(kp, m2):
        s = ja.Simulation(**{**sim.__dict__, "plant": ja.TwoLinkArm(m2=m2)})
        return jnp.sum(ja.evaluate(s, ja.Gains(kp=kp, kv=20.0)).ise)

    kp = jnp.array([100.0, 50.0])
    gk, gm = jax.grad(cost, argnums=(0, 1))(kp, 1.0)
    fd_m = (cost(kp, 1.0 + 1e-5) - cost(kp, 1.0 - 1e-5)) / 2e-5
    np.testing.assert_allclose(gm, fd_m, rtol=1e-5)
    fd_k = central_difference(lambda k: cost(k, 1.0), np.asarray(kp))
    np.testing.assert_allclose(gk, fd_k, rtol=1e-5)


def test_vmap_of_grad_equals_grad_of_vmap():
    cost = make_cost(ja.book_simulation(ja.classical_pid, u_max=35.0, saturation="smooth",
                                        duration=0.3, dtype="float64"))
    thetas = jnp.array([[2500.0, 100.0, 1000.0], [900.0, 60.0, 300.0], [400.0, 40.0, 0.0]])
    per = jax.vmap(jax.grad(cost))(thetas)
    total = jax.grad(lambda th: jnp.sum(jax.vmap(cost)(th)))(thetas)
    np.testing.assert_allclose(per, total, rtol=1e-12)
    for i in range(3):
        np.testing.assert_allclose(per[i], jax.grad(cost)(thetas[i]), rtol=1e-12)


def test_gradient_finite_for_unstable_gains():
    cost = make_cost(ja.book_simulation(ja.classical_pid, duration=1.0))
    for theta in ([100.0, -30.0, 0.0], [2500.0, 1.0, 1e6], [1e7, 1e3, 1e7]):
        g = jax.grad(cost)(jnp.asarray(theta, jnp.float32))
        assert np.all(np.isfinite(np.asarray(g))), (theta, g)
        assert np.isfinite(float(cost(jnp.asarray(theta, jnp.float32))))


# 97 samples (a prime): 10 segments of 9 and a tail of 7; 200: 20 segments of 10, no tail
@pytest.mark.parametrize("duration, tail", [(0.097, 7), (0.2, 0)])
def test_segmented_checkpointing_gives_the_same_gradient_and_trace(duration, tail):
    from jaxarm.rollout import _segment_length

    sim = ja.book_simulation(ja.classical_pid, u_max=35.0, saturation="smooth", duration=duration, dtype="float64")
    assert _segment_length(sim.samples) > 1 and sim.samples % _segment_length(sim.samples) == tail
    cost = make_cost(sim)
    theta = jnp.array([2500.0, 100.0, 1000.0])
    reverse = jax.grad(cost)(theta)  # through the segmented, checkpointed scan
    forward = jax.jacfwd(cost)(theta)  # forward mode does not see the checkpoints
    np.testing.assert_allclose(reverse, forward, rtol=1e-10)
    gains = ja.Gains(2500.0, 100.0, 1000.0)
    trace = ja.rollout(sim, gains)
    assert trace.t.shape == (sim.steps,)
    np.testing.assert_allclose(trace.t, np.arange(sim.steps) * sim.dt, rtol=0, atol=1e-12)
    # the first 50 steps equal an unsegmented (50-sample) rollout: segments and tail are joined in order
    short = ja.rollout(ja.book_simulation(ja.classical_pid, u_max=35.0, saturation="smooth", duration=0.05,
                                          dtype="float64"), gains)
    assert _segment_length(50) == 1
    np.testing.assert_allclose(trace.q[:50], short.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(trace.u_cmd[:50], short.u_cmd, rtol=0, atol=1e-9)


def test_segments_divide_the_steps_where_they_can_so_the_body_is_in_the_program_once():
    """Segments of about sqrt(N) steps: a divisor of N within a factor 2 of sqrt(N) where there is one, so the
    checkpointed rollout has no tail scan (a second copy of the loop's body); memory stays about 2 sqrt(N)."""
    import math

    from jaxarm.rollout import _segment_length

    for n in range(64, 6000):
        seg, root = _segment_length(n), math.sqrt(n)
        has = any(n % d == 0 and root / 2 <= d <= 2 * root for d in range(2, n))
        assert (n % seg == 0) == has, n
        assert n // seg + seg <= 2.5 * root + 2, (n, seg)

    def scans(jaxpr):
        count = 0
        for eqn in jaxpr.eqns:
            count += eqn.primitive.name == "scan"
            for v in eqn.params.values():
                for sub in v if isinstance(v, (tuple, list)) else (v,):
                    inner = getattr(sub, "jaxpr", sub)
                    if hasattr(inner, "eqns"):
                        count += scans(inner)
        return count

    for duration, expected in ((1.0, 2), (0.997, 3)):  # 1,000 samples: 40 x 25; 997 (a prime): 32 x 31 + 5
        sim = ja.book_simulation(ja.pd_gravity, duration=duration)
        assert scans(jax.make_jaxpr(lambda g: ja.evaluate(sim, g).ise)(ja.Gains(2500.0, 100.0)).jaxpr) == expected


def _primitives(jaxpr):
    """Every primitive name in a closed jaxpr, sub-jaxprs (scan, checkpoint, jit) included."""
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    names |= _primitives(inner)
    return names


def test_components_transposes_to_one_concatenation():
    """``components`` splits like indexing and its reverse-mode transpose is a concatenation, not
    one zero-padded copy per component (what made the rollout's backward step ~35 % slower)."""
    from jaxarm._pytree import components

    a = jnp.asarray([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    parts = components(a)
    assert len(parts) == 3 and all(np.array_equal(p, a[i]) for i, p in enumerate(parts))
    w = jnp.asarray([[1.0, -2.0], [0.5, 3.0], [-1.0, 0.25]])
    f = lambda a: sum(jnp.sum(wi * p**2) for wi, p in zip(w, components(a)))
    np.testing.assert_array_equal(jax.grad(f)(a), 2 * w * a)
    assert "pad" in _primitives(jax.make_jaxpr(jax.grad(lambda a: sum(jnp.sum(a[i] ** 2) for i in range(3))))(a).jaxpr)
    assert "pad" not in _primitives(jax.make_jaxpr(jax.grad(f))(a).jaxpr)
    # the two-link arm's closed-form dynamics and the whole rollout's gradient are free of them
    arm = ja.TwoLinkArm()
    q, qd, u = jnp.asarray([0.3, -0.2]), jnp.asarray([0.1, 0.4]), jnp.asarray([5.0, -1.0])
    fd = lambda q, qd, u: jnp.sum(arm.forward_dynamics(q, qd, u) ** 2)
    assert "pad" not in _primitives(jax.make_jaxpr(jax.grad(fd, argnums=(0, 1, 2)))(q, qd, u).jaxpr)
    two = jnp.asarray([20.0, 20.0])
    for law in (ja.classical_pd, ja.classical_pid, ja.pd_gravity, ja.pid_computed_torque):  # M, V, G all used
        sim = ja.book_simulation(law, duration=0.05, u_max=35.0)
        cost = lambda kp: jnp.sum(ja.evaluate(sim, ja.Gains(kp=kp, kv=two, ki=two)).ise)
        assert "pad" not in _primitives(jax.make_jaxpr(jax.grad(cost))(jnp.asarray([100.0, 100.0])).jaxpr), law
