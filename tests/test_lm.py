"""The Levenberg-Marquardt tuner: residuals against the cost, steps, exploration, and scipy's solver."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares

import jaxarm as ja
from tuning import lm
from tuning.config import PLAIN, TuneConfig
from tuning.params import to_params
from tuning.problem import build_problem, objective


@pytest.fixture(scope="module")
def f64():
    ja.enable_float64()


def _problem(**kw):
    base = dict(PLAIN, duration=0.5, float64=True, per_joint=False, train_saturation="hard")
    return build_problem(TuneConfig(**{**base, **kw}))


def test_squared_residuals_are_the_cost(f64):
    """mse + effort + commanded excess: |r|^2 equals the cost, and the value equals the tuner's objective."""
    prob = _problem(effort_weight=1e-6, torque_weight=1e-3, u_max=[20.0], margin_weight=0.0)
    f_res = lm.objective_with_residuals(prob.final, prob.space, prob.spec)
    f = objective(prob.final, prob.space, prob.spec)
    for theta in (prob.theta0, prob.theta0 + np.array([0.7, -0.3, 0.5])):
        c, r = f_res(jnp.asarray(theta))
        np.testing.assert_allclose(float(c), float(f(jnp.asarray(theta))), rtol=1e-12)
        np.testing.assert_allclose(float(jnp.sum(r**2)), float(c), rtol=1e-9)


def test_jacobian_of_the_residuals_gives_the_gradient(f64):
    """For a sum of squares grad = 2 J^T r: the forward-mode Jacobian and the cost's gradient agree."""
    prob = _problem(per_joint=True, margin_weight=0.0)
    f_res = lm.objective_with_residuals(prob.final, prob.space, prob.spec)
    theta = jnp.asarray(prob.theta0) + 0.2
    _, r = f_res(theta)
    J = jax.jacfwd(lambda t: f_res(t)[1])(theta)
    g = jax.grad(lambda t: f_res(t)[0])(theta)
    np.testing.assert_allclose(np.asarray(2 * J.T @ r), np.asarray(g), rtol=1e-8, atol=1e-14)


def test_scenario_residuals_carry_the_aggregate_weights(f64):
    """Mean over a scenario set: |r|^2 is the weighted mean; worst case: the active scenario's share."""
    for agg in ("mean", "worst"):
        prob = _problem(scenario_set="default", aggregate=agg, tv_weight=0.0, margin_weight=0.0)
        f_res = lm.objective_with_residuals(prob.final_set, prob.space, prob.spec)
        c, r = f_res(jnp.asarray(prob.theta0))
        np.testing.assert_allclose(float(jnp.sum(r**2)), float(c), rtol=1e-9)


def test_surrogate_residuals_are_the_hard_ones_without_curvature_where_the_torque_is_held(f64):
    """train_saturation "surrogate": residuals and objective equal the hard model's; its Jacobian sees the
    knee (unlike the hard one), but the torque-variation rows of a pair of samples both held at the limit
    stay zero, as under the hard clip (they would otherwise get the IRLS floor's large weight)."""
    kw = dict(tv_weight=1e-6, u_max=[35.0], margin_weight=0.0)
    hard, sur = _problem(**kw), _problem(**kw, train_saturation="surrogate")
    theta = jnp.asarray(hard.theta0)
    fh = lm.objective_with_residuals(hard.train, hard.space, hard.spec)
    fs = lm.objective_with_residuals(sur.train, sur.space, sur.spec)
    (ch, rh), (cs, rs) = fh(theta), fs(theta)
    assert float(ch) == float(cs)
    np.testing.assert_array_equal(rh, rs)
    jh = np.asarray(jax.jacfwd(lambda t: fh(t)[1])(theta))
    js = np.asarray(jax.jacfwd(lambda t: fs(t)[1])(theta))
    tr = ja.rollout(hard.final, to_params(theta, hard.space))
    n_e = tr.e.size
    held = np.abs(np.asarray(tr.u_applied)) >= 35.0
    pairs = (held[1:] & held[:-1]).ravel()
    assert pairs.sum() > 10 and (~pairs).sum() > 10  # it does saturate, and not throughout
    assert jh.shape == js.shape == (n_e + pairs.size, 3)
    np.testing.assert_array_equal(js[n_e:][pairs], 0.0)
    np.testing.assert_array_equal(jh[n_e:][pairs], 0.0)
    assert np.abs(js[:n_e] - jh[:n_e]).max() > 1e-3 * np.abs(jh[:n_e]).max()  # the knee is seen


def test_penalty_residuals_enter_value_and_residuals(f64):
    prob = _problem(min_gain_margin=2.0, min_delay_margin=1, tv_weight=0.0)
    f_res = lm.objective_with_residuals(prob.final, prob.space, prob.spec, prob.constraints)
    f = objective(prob.final, prob.space, prob.spec, prob.constraints)
    theta = jnp.log(jnp.asarray([9000.0, 700.0, 8000.0]))  # outside the margins: the penalty is on
    c, r = f_res(theta)
    np.testing.assert_allclose(float(c), float(f(theta)), rtol=1e-12)
    np.testing.assert_allclose(float(jnp.sum(r**2)), float(c), rtol=1e-9)
    assert float(c) > float(objective(prob.final, prob.space, prob.spec)(theta)) * 1.5


def test_steps_never_raise_the_cost_and_reach_scipys_least_squares_optimum(f64):
    """On a smooth problem with an interior optimum (PD, no torque limit, an effort term) the tuner's
    LM reaches the optimum that scipy's trust-region least squares finds on the same residuals."""
    prob = _problem(law="classical_pd", u_max=[float("inf")], margin_weight=0.0, kp=[400.0], kv=[30.0],
                    effort_weight=1e-5)
    f_res = lm.objective_with_residuals(prob.final, prob.space, prob.spec)
    f_val = objective(prob.final, prob.space, prob.spec)
    step = jax.jit(lm.make_step(f_res, f_val, max_step=1.0))
    th = jnp.asarray(prob.theta0)[None]
    state = lm.init(th)
    values = []
    for _ in range(15):
        th, state, v, _ = step(th, state)
        values.append(float(v[0]))
    assert all(b <= a for a, b in zip(values, values[1:]))
    ours = float(f_val(th[0]))
    res_fn = jax.jit(lambda t: f_res(t)[1])
    jac_fn = jax.jit(jax.jacfwd(lambda t: f_res(t)[1]))
    ref = least_squares(lambda t: np.asarray(res_fn(jnp.asarray(t))), np.asarray(prob.theta0),
                        jac=lambda t: np.asarray(jac_fn(jnp.asarray(t))), method="trf", xtol=1e-12, ftol=1e-12)
    theirs = float(np.sum(ref.fun**2))
    assert ours <= theirs * (1 + 1e-9)
    assert ours < 0.99 * values[0]


def test_step_lengths_are_bounded_and_damping_grows_on_failure():
    g = jnp.asarray([1.0, -2.0])
    jr = jnp.asarray([[1.0, 0.0], [0.0, 1e-6]])  # one direction almost without curvature
    steps = lm.direction(g, jr, jnp.asarray([1e-6, 1.0, 1e3]), max_step=0.5)
    assert np.all(np.linalg.norm(np.asarray(steps), axis=1) <= 0.5 + 1e-12)
    assert np.all(np.asarray(steps @ g) < 0)  # every step goes downhill

    def f(theta):  # a cost no step can lower: the point stays, the damping grows
        return jnp.sum(theta**2), jnp.zeros(1) + theta[0] * 0
    step = lm.make_step(f, lambda t: jnp.sum(t**2) + 1.0, max_step=1.0)
    th = jnp.asarray([[0.3, 0.4]])
    new, state, _, _ = step(th, lm.init(th))
    np.testing.assert_array_equal(np.asarray(new), np.asarray(th))
    assert float(state.lam[0]) > lm.LAM0


def test_latin_hypercube_has_one_point_per_slice():
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 5.0, 3.0])
    pts = lm.latin_hypercube(16, lo, hi, seed=3)
    assert pts.shape == (16, 3) and np.all(pts >= lo) and np.all(pts <= hi)
    for j in range(3):
        slices = np.floor((pts[:, j] - lo[j]) / (hi[j] - lo[j]) * 16).astype(int)
        assert sorted(slices) == list(range(16))


def test_exploration_ranks_constraints_first_and_reports_theta0():
    def judge(th):  # cost: distance to 1; feasible only for theta[0] < 0.5
        th = np.asarray(th)
        return np.sum((th - 1.0) ** 2, 1), th[:, 0] < 0.5
    theta0 = np.zeros(2)
    pts, c, ok, initial, _ = lm.explore(judge, theta0, 40, 2.0, 3, seed=0, batch=8)
    assert pts.shape == (3, 2) and np.all(ok) and np.all(pts[:, 0] < 0.5)
    assert list(c) == sorted(c)
    assert initial == (2.0, True)


def test_stall_needs_every_start_flat_for_the_whole_window():
    flat = [[1.0, 2.0]] * (lm.STALL_STEPS + 1)
    assert lm.stalled(flat)
    assert not lm.stalled(flat[:-1])  # not enough steps yet
    moving = [[1.0, 2.0]] * lm.STALL_STEPS + [[1.0, 2.0 * (1 - 10 * lm.STALL_RTOL)]]
    assert not lm.stalled(moving)  # one start still improving keeps the steps going
    assert lm.stalled([[1.0, np.inf]] * lm.STALL_STEPS + [[1.0, np.inf]])  # a diverged start counts as flat


def _crease(th):
    """|x - y| + 0.1 (x + y - 2)^2 per row: a V across the line x = y, whose minimum (1, 1) lies on the crease."""
    th = np.asarray(th, float)
    return np.abs(th[:, 0] - th[:, 1]) + 0.1 * (th[:, 0] + th[:, 1] - 2.0) ** 2


def test_levenberg_marquardt_stalls_on_a_crease_where_the_polish_descends(f64):
    """The case the polish is for: a Gauss-Newton step across a kink is refused, a ranking search slides along it."""
    def f_res(t):
        r = jnp.stack([jnp.sqrt(jnp.abs(t[0] - t[1]) + 1e-300), jnp.sqrt(0.1) * (t[0] + t[1] - 2.0)])
        return jnp.sum(r**2), r
    step = lm.make_step(f_res, lambda t: f_res(t)[0], max_step=1.0)
    th = jnp.asarray([[-1.0, -1.0]])
    state = lm.init(th)
    for _ in range(30):
        th, state, _, _ = step(th, state)
    lm_cost = float(_crease(np.asarray(th))[0])
    assert lm_cost > 0.3  # stuck on the crease, far from the minimum 0

    def judge(x):
        return _crease(x), np.ones(len(x), bool)
    (best, cost, ok, _), hist = lm.polish(judge, np.asarray(th[0]), 800, 0.3, batch=4, seed=0)
    assert ok and cost < 1e-3 * lm_cost and np.allclose(best, 1.0, atol=0.05)
    assert hist["evaluations"][-1] <= 800 and hist["evaluations"][-1] % lm.POLISH_POPSIZE == 0
    assert list(hist["best_cost"]) == sorted(hist["best_cost"], reverse=True)  # best so far never rises


def test_polish_ranks_by_the_first_cost_and_reports_the_third():
    """The tuner's polish ranks by the objective (aggregate plus penalty) and reports the aggregate: with
    (x0 - 1)^2 + x1^2 to rank by and x0^2 + x1^2 to report, it ends near (1, 0) and reports about 1."""
    def judge(x):
        x = np.asarray(x, float)
        return (x[:, 0] - 1.0) ** 2 + x[:, 1] ** 2, np.ones(len(x), bool), x[:, 0] ** 2 + x[:, 1] ** 2
    (best, cost, ok, _), hist = lm.polish(judge, np.zeros(2), 640, 0.3, batch=4, seed=0)
    assert ok and np.allclose(best, [1.0, 0.0], atol=0.05)
    assert cost == pytest.approx(best[0] ** 2 + best[1] ** 2) and cost == pytest.approx(1.0, abs=0.1)


def test_polish_ranks_constraints_first_and_rounds_the_budget_down():
    def judge(x):  # cost falls to the right, but only x[0] < 0 meets the constraints
        x = np.asarray(x)
        return -x[:, 0], x[:, 0] < 0.0
    (best, cost, ok, _), _ = lm.polish(judge, np.array([-0.5, 0.0]), 320, 0.2, batch=3, seed=1)
    assert ok and best[0] < 0.0 and cost > 0.0
    assert lm.polish(judge, np.zeros(2), 17, 0.2, batch=3, seed=1)[0] is None  # popsize 18 > budget


def test_cma_object_is_the_baseline_and_minimises_a_rotated_ellipsoid():
    from tuning.cma import CMA
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    A = Q @ np.diag(10.0 ** np.arange(5)) @ Q.T
    es = CMA(np.ones(5), 0.5, 12, seed=2)
    for _ in range(400):
        x = es.ask()
        es.tell(x, np.einsum("bi,ij,bj->b", x, A, x))
    assert float(es.mean @ A @ es.mean) < 1e-10
    with pytest.raises(ValueError, match="popsize"):
        CMA(np.zeros(2), 0.5, 1, seed=0)
    with pytest.raises(ValueError, match="sigma"):
        CMA(np.zeros(2), -1.0, 8, seed=0)
    lo, hi = -np.ones(2), np.ones(2)
    x = CMA(np.zeros(2), 5.0, 64, seed=0, lo=lo, hi=hi).ask()
    assert np.all(x >= lo) and np.all(x <= hi)
