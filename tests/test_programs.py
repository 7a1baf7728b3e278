"""One compiled program per problem: a scenario set whose plants differ runs as one program, the
no-limit check reuses the nominal trace's program, and the margins compile once per loop structure."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from jaxarm import analysis
from jaxarm.cache import CompileCounter
from tuning import scenarios
from tuning.config import TuneConfig
from tuning.params import to_params
from tuning.problem import batched_judge, build_problem, scenario_costs
from tuning.report import checks_report, margins_report, trace_report

SHORT = dict(duration=0.3, scenarios=[{"name": "nominal"}, {"name": "light", "payload": -0.2},
                                     {"name": "heavy", "mass_scale": 1.1}, {"name": "lighter", "payload": -0.4}])


def test_a_scenario_set_whose_plants_differ_is_one_program_equal_to_per_scenario_programs():
    problem = build_problem(TuneConfig(**SHORT))
    judge = batched_judge(problem)
    theta = np.repeat(np.asarray(problem.theta0, np.float32)[None], 2, 0)
    theta[1] += 3.0
    x = jnp.asarray(theta)
    with CompileCounter() as c:
        agg, ok, per, summaries, objective = judge(x)
        per.block_until_ready()
    assert c.requests == 1, c.requests  # the whole set, 4 plants, in one program
    cfg = TuneConfig(**SHORT)
    for i, item in enumerate(SHORT["scenarios"]):  # each scenario alone, its own program
        alone = scenarios.build(cfg, "hard", items=[item])
        for j in range(2):
            gains = to_params(jnp.asarray(theta[j]), problem.space)
            cost = scenario_costs(alone, gains, problem.spec)[0][0]
            np.testing.assert_allclose(float(per[j, i]), float(cost), rtol=2e-6)
    # the objective the polish ranks by: the aggregate plus the constraint penalty, where the steps' objective
    # puts it; the second gain set, 20x the first's, is past the gain margin, so its penalty is not zero
    from tuning.problem import penalty
    pens = [float(penalty(problem.constraints, to_params(jnp.asarray(theta[j]), problem.space))) for j in range(2)]
    assert pens[0] == 0.0 and pens[1] > 0.0, pens
    np.testing.assert_allclose(np.asarray(objective), np.asarray(agg) + np.asarray(pens), rtol=1e-6)


def test_the_no_limit_check_reuses_the_nominal_program_and_margins_compile_once_per_structure():
    problem = build_problem(TuneConfig(duration=0.3))
    gains = ja.Gains(jnp.array([2500.0, 2000.0]), jnp.array([100.0, 80.0]), jnp.array([1000.0, 900.0]))
    trace_report(problem.final, gains)
    with CompileCounter() as checks:
        out = checks_report(problem, gains)
    assert set(out) == {"fine_dt", "period_x2", "no_limit"}
    assert checks.requests <= 3, checks.requests  # dt/4, 2T and the cost; no_limit runs the nominal program
    with CompileCounter() as again:
        checks_report(problem, gains)
    assert again.requests == 0
    sims = [s for s in problem.final_set.sims]
    margins_report(sims[0], gains)
    with CompileCounter() as other:  # another scenario of the same loop structure (a lighter payload)
        m = margins_report(dataclasses.replace(sims[0], plant=sims[1].plant), gains)
    assert m["gain_margin"] > 1 and other.requests == 0, other.requests
    assert analysis.loop_margins(sims[0], gains) is not None


def test_a_tied_carry_is_unchanged_batched_from_the_start_and_traced_once_per_layer():
    """tied_to adds an exact zero that depends on the inputs: values (an infinite limit among the inputs
    included) and gradients are unchanged, the result is batched under vmap wherever an input is, and the
    rollout's scan body is batched once per vmap layer instead of once per carry found to change."""
    import jax
    from jax._src.interpreters import batching

    from jaxarm._pytree import tied_to

    x = jnp.array([1.0, -2.0, 3.0])
    tree = (jnp.zeros(2), jnp.array(3, jnp.int32), jnp.array(False), jnp.ones(()))
    out = tied_to(tree, {"gains": x, "limit": jnp.inf, "key": jnp.array([1, 2], jnp.uint32)})
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(tree)):
        assert a.dtype == b.dtype and np.array_equal(np.asarray(a), np.asarray(b))
    g = jax.grad(lambda v: jnp.sum(tied_to(jnp.ones(2), v)) + jnp.sum(v ** 2))(x)
    np.testing.assert_array_equal(np.asarray(g), np.asarray(2 * x))
    with pytest.raises(ValueError):  # batched: it cannot be returned as unbatched
        jax.vmap(lambda v: tied_to(jnp.zeros(2), v), out_axes=None)(jnp.ones((4, 3)))
    assert jax.vmap(lambda v: jnp.zeros(2), out_axes=None)(jnp.ones((4, 3))).shape == (2,)  # untied: unbatched

    problem = build_problem(TuneConfig(duration=0.05))
    calls = []
    original = batching.batch_jaxpr

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    theta = jnp.asarray(np.repeat(np.asarray(problem.theta0, np.float32)[None], 2, 0))
    sim = problem.final
    f = lambda th: jax.vmap(lambda t: ja.evaluate(sim, to_params(t, problem.space)).ise)(th)
    batching.batch_jaxpr = counting
    try:
        jax.make_jaxpr(f)(theta)
    finally:
        batching.batch_jaxpr = original
    # 50 samples: one scan (no segments), batched once; untied, the fixpoint needs more passes, one more
    # for each carry found to start unbatched and come out batched
    assert len(calls) == 1, len(calls)


def _scans(jaxpr) -> int:
    """The scans in ``jaxpr`` and in every jaxpr nested in it."""
    from jax.extend import core

    count = 0
    for eqn in jaxpr.eqns:
        count += eqn.primitive.name == "scan"
        for p in eqn.params.values():
            for sub in p if isinstance(p, (tuple, list)) else (p,):
                if isinstance(sub, core.ClosedJaxpr):
                    count += _scans(sub.jaxpr)
                elif isinstance(sub, core.Jaxpr):
                    count += _scans(sub)
    return count


def test_a_six_joint_rollout_s_loops_are_each_batched_and_differentiated_once():
    """On the PUMA 560 the RK4 stages run as a loop of their own (jaxarm.integrate.rk4_step, unroll=False)
    whose carry starts at zeros: tied to the state, it is batched and has a tangent from the start, so the
    forward-mode Jacobian over a batch of gain sets (the tuner's shape: vmap over gains of vmap over tangents
    of jvp) batches and differentiates every scan of the rollout once per layer.  Untied, each layer's
    fixpoint traced the stages' body (the arm's dynamics, the largest part of the program) a second time."""
    import sys

    import jax
    from jax._src.interpreters import ad, batching

    problem = build_problem(TuneConfig(arm="puma560", duration=0.02, scenario_set="nominal"))
    sim = problem.final
    theta = jnp.asarray(np.repeat(np.asarray(problem.theta0, np.float32)[None], 2, 0))

    def ise(t):
        return jnp.sum(ja.evaluate(sim, to_params(t, problem.space)).ise)

    def jac(th):
        basis = jnp.eye(th.shape[1], dtype=th.dtype)
        return jax.vmap(lambda t: jax.vmap(lambda v: jax.jvp(ise, (t,), (v,))[1])(basis))(th)

    scans = _scans(jax.make_jaxpr(ise)(theta[0]).jaxpr)
    assert scans >= 2, scans  # the samples' loop and the stages' (and the substeps' where the plant steps finer)
    counts = {"batch": 0, "jvp": 0}
    batch, jvp = batching.batch_jaxpr, ad.jvp_jaxpr
    rules = {"batch": "_scan_batching_rule", "jvp": "_scan_jvp"}

    def counting(name, fn):
        def wrapped(*args, **kwargs):  # the calls of the scan's own rules (each fixpoint pass is one)
            counts[name] += sys._getframe(1).f_code.co_name == rules[name]
            return fn(*args, **kwargs)

        return wrapped

    batching.batch_jaxpr, ad.jvp_jaxpr = counting("batch", batch), counting("jvp", jvp)
    try:
        jax.make_jaxpr(jac)(theta)
    finally:
        batching.batch_jaxpr, ad.jvp_jaxpr = batch, jvp
    # two vmap layers over every scan, one jvp
    assert counts == {"batch": 2 * scans, "jvp": scans}, (counts, scans)
