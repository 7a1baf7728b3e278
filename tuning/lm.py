"""Exploration and Levenberg-Marquardt refinement: the tuner's default optimiser.

The tracking cost is a sum of squares.  With ``cost = "mse"`` the error term
is sum_k e_k^2 dt / W over the cost window (the Summary's Riemann sum), so it
is |r|^2 for the residual vector r_k = e_k sqrt(dt / W); the effort and
commanded-excess terms and the margin penalty are sums of squares too.  One
forward-mode pass with one tangent per parameter (1 + P rollouts) gives the
residuals' Jacobian Jr and the gradient g of the whole objective, hence the
Gauss-Newton matrix H = 2 Jr^T Jr, at no more cost than the gradient alone.
The torque-variation term sum |du| is not a square: it enters H by its
iteratively-reweighted curvature (du^2 / (2 |du0|), |du0| held at the current
point), and a worst or CVaR aggregate weights each scenario's residuals by
its share of the aggregate at the current point.  The residuals serve H
only; the value and g are always those of the objective itself.

A step solves (H + lam diag(H)) d = -g for several damping values at once
(the trial rollouts of one batch), bounded to ``max_step`` in log-gain
units, and keeps the best trial if it lowers the cost; otherwise the point
stays and the damping grows.  Before the first step an exploration phase
evaluates a Latin-hypercube sample of the log-gain box on the hard-limit
model and starts from the best points (those meeting the constraints first),
so the refinement starts in the best basins found rather than near the
configured gains only.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxarm as ja
from tuning import costs, scenarios
from tuning.cma import CMA
from tuning.params import to_params
from tuning.problem import penalty_residuals

SQUARED_TERMS = ("mse", "ise")  # error terms that are sums of squares
DAMPING_FACTORS = (0.01, 0.1, 1.0, 10.0, 100.0)  # trials per step (one batch): lam times these
LAM0 = 1e-2
LAM_MIN, LAM_MAX = 1e-8, 1e8


class LMState(NamedTuple):
    lam: jnp.ndarray  # damping, one per start


def init(thetas) -> LMState:
    return LMState(jnp.full(thetas.shape[:1], LAM0, thetas.dtype))


def _residuals(sim: ja.Simulation, tr: ja.Trace, spec: costs.CostSpec):
    """Residuals whose squares sum to the squared terms of :func:`tuning.costs.cost` for this trace."""
    dt = jnp.asarray(sim.dt, tr.e.dtype)
    w0, w1 = sim.cost_window
    inside = ((tr.t >= w0) & (tr.t < w1)).astype(tr.e.dtype)[:, None]
    scale = dt if spec.kind == "ise" else dt / jnp.maximum(tr.summary.window_time, 1e-12)
    parts = [tr.e * inside * jnp.sqrt(scale)]
    if spec.effort_weight:
        parts.append(tr.u_applied * jnp.sqrt(spec.effort_weight * dt / sim.duration))
    if spec.torque_weight:
        u_max = jnp.asarray(sim.u_max, tr.e.dtype)
        parts.append(jnp.maximum(jnp.abs(tr.u_cmd) - u_max, 0.0) * jnp.sqrt(spec.torque_weight * dt / sim.duration))
    if spec.tv_weight:  # |du| is not a square: its iteratively-reweighted curvature du^2 / |du0| (held)
        du = jnp.diff(tr.u_applied, axis=0)
        ref = jax.lax.stop_gradient(jnp.abs(du))
        floor = 1e-3 * jnp.mean(ref) + 1e-12
        # a pair of samples both held at the limit has du = 0 whatever the gains do nearby (the clip's
        # slope is 0 there): no curvature, which the floor's weight would otherwise give it under a
        # saturation model with a derivative at the limit (train_saturation "surrogate")
        held = jnp.abs(jax.lax.stop_gradient(tr.u_applied)) >= jnp.asarray(sim.u_max, tr.e.dtype)
        free = ~(held[1:] & held[:-1])
        parts.append(jnp.where(free, du, 0.0) / jnp.sqrt(2.0 * jnp.maximum(ref, floor))
                     * jnp.sqrt(spec.tv_weight / sim.duration))
    return jnp.concatenate([p.ravel() for p in parts])


def objective_with_residuals(target, space, spec: costs.CostSpec, constraints=None) -> Callable:
    """theta -> (objective, residuals): the objective of :func:`tuning.problem.objective` (same value),
    and the weighted residuals whose Jacobian gives the Gauss-Newton matrix."""
    if spec.kind not in SQUARED_TERMS:
        raise ValueError(f"optimizer 'lm' needs a sum-of-squares cost, one of {SQUARED_TERMS} (got {spec.kind!r}); "
                         "use optimizer adam for it")

    def one(sim, gains):
        tr = ja.rollout(sim, gains)
        return costs.cost(tr.summary, spec, sim.duration), _residuals(sim, tr, spec)

    def f(theta):
        gains = to_params(theta, space)
        if isinstance(target, ja.Simulation):
            c, r = one(target, gains)
        else:
            cs, rs = scenarios.evaluate(target, gains, one)  # (S,), (S, residuals) in set order
            c = scenarios.aggregate(cs, target)
            share = jax.lax.stop_gradient(jax.grad(lambda x: scenarios.aggregate(x, target))(cs))
            r = (jnp.sqrt(share)[:, None] * rs).ravel()
        if constraints is not None:
            rp = penalty_residuals(constraints, gains)
            if rp is not None:
                rp = jnp.asarray(rp, c.dtype)
                c = c + jnp.sum(rp**2)
                r = jnp.concatenate([r, rp])
        return c, r

    return f


def direction(g, jr, lam, max_step: float):
    """Levenberg-Marquardt steps for each damping in ``lam`` (K,): (K, P), each at most max_step long."""
    h = 2.0 * jr.T @ jr
    d = jnp.diag(h)
    d = jnp.maximum(d, 1e-9 * jnp.maximum(jnp.max(d), 1e-30))  # scale-invariant damping, never singular

    def solve(l):
        step = -jnp.linalg.solve(h + l * jnp.diag(d), g)
        n = jnp.linalg.norm(step)
        step = jnp.where(jnp.isfinite(n), step, -g / jnp.maximum(jnp.linalg.norm(g), 1e-30))
        n = jnp.linalg.norm(step)
        return step * jnp.minimum(1.0, max_step / jnp.maximum(n, 1e-30))

    return jax.vmap(solve)(lam)


def make_step(f_res: Callable, f_value: Callable, max_step: float) -> Callable:
    """The batched LM step: (thetas (B, P), LMState) -> (thetas, state, values, |grad|).

    ``values`` are the objective at the incoming thetas (as the gradient tuners report).
    Rollouts per start: 1 + P (value, gradient and Jacobian) + len(DAMPING_FACTORS) trials.
    """
    factors = jnp.asarray(DAMPING_FACTORS)

    def one(theta, lam):
        basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
        (c, r), (dc, dr) = jax.vmap(lambda v: jax.jvp(f_res, (theta,), (v,)))(basis)
        c, g, jr = c[0], dc, dr.T
        ok = jnp.isfinite(c) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(jr))
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        jr = jnp.where(jnp.isfinite(jr), jr, 0.0)
        lams = lam * factors.astype(lam.dtype)
        steps = direction(g, jr, lams, max_step)
        trial = jax.vmap(f_value)(theta[None, :] + steps)
        trial = jnp.where(jnp.isfinite(trial), trial, jnp.inf)
        k = jnp.argmin(trial)
        better = ok & (trial[k] < c)
        new_theta = jnp.where(better, theta + steps[k], theta)
        new_lam = jnp.where(better, lams[k] * 0.5, lams[-1] * 10.0)
        new_lam = jnp.clip(new_lam, LAM_MIN, LAM_MAX).astype(lam.dtype)
        value = jnp.where(jnp.isfinite(c), c, costs.DIVERGED_COST)
        return new_theta, new_lam, value, jnp.linalg.norm(g)

    def step(thetas, state: LMState):
        th, lam, values, gnorm = jax.vmap(one)(thetas, state.lam)
        return th, LMState(lam), values, gnorm

    return step


def latin_hypercube(n: int, lo: np.ndarray, hi: np.ndarray, seed: int) -> np.ndarray:
    """n points of the box [lo, hi], one in each of n equal slices of every axis."""
    rng = np.random.default_rng(seed)
    d = len(lo)
    u = (np.stack([rng.permutation(n) for _ in range(d)], 1) + rng.uniform(size=(n, d))) / n
    return lo + u * (hi - lo)


def explore(judge: Callable, theta0: np.ndarray, n: int, span: float, keep: int, seed: int, batch: int):
    """The ``keep`` best of theta0 and a Latin-hypercube sample of n - 1 points of theta0 +- span.

    ``judge``: thetas (batch, P) -> (costs, feasible) or (costs, feasible, objectives); the sample goes
    through it in chunks of ``batch`` (the last padded, so one compiled size serves).  Ranked with the
    constraints met first, then by cost (those that meet none by objective, where given).  Returns (thetas
    (keep, P), their costs, their feasibility, (cost, feasible) of theta0 itself, their objectives or None).
    """
    theta0 = np.asarray(theta0, float)
    pts = np.concatenate([theta0[None], latin_hypercube(max(n - 1, 0), theta0 - span, theta0 + span, seed)])
    c, ok, *rest = judge_in_chunks(judge, pts, batch)
    objective = rest[0] if rest else None
    order = feasible_first(c, ok, objective)[:keep]
    return (pts[order], c[order], ok[order], (float(c[0]), bool(ok[0])),
            None if objective is None else objective[order])


def judge_in_chunks(judge: Callable, pts: np.ndarray, batch: int):
    """(costs, feasible, ...) of every row of ``pts`` by ``judge`` in chunks of ``batch`` (the last padded,
    so one compiled size serves); a cost that is not finite becomes inf.  Outputs after the first two (as
    floats) are passed through."""
    outs = []
    for i in range(0, len(pts), batch):
        chunk = pts[i:i + batch]
        pad = np.repeat(chunk[-1:], batch - len(chunk), 0)
        outs.append([np.asarray(x)[:len(chunk)] for x in judge(np.concatenate([chunk, pad]))])
    c, ok, *rest = (np.concatenate(x) for x in zip(*outs))
    c = np.asarray(c, float)
    return (np.where(np.isfinite(c), c, np.inf), np.asarray(ok, bool), *(np.asarray(x, float) for x in rest))


def feasible_first(c: np.ndarray, ok: np.ndarray, objective=None) -> list:
    """Indices from best to worst: those meeting the constraints first, then by cost; those that do not by
    ``objective`` where given (the cost with the penalty: the least violation first)."""
    rank = c if objective is None else np.where(np.asarray(ok, bool), c, objective)
    return sorted(range(len(c)), key=lambda j: (not bool(ok[j]), float(rank[j])))


STALL_STEPS = 3  # LM has stalled when over this many steps
STALL_RTOL = 1e-5  # no start lowered its objective by more than this fraction
POLISH_POPSIZE = 16  # samples per generation of the polishing phase (rounded up to a multiple of the batch)


def stalled(train_cost: list) -> bool:
    """True when over the last STALL_STEPS steps no start lowered its objective by more than STALL_RTOL.

    ``train_cost``: the per-start objective values of every step so far (the history's ``train_cost``)."""
    if len(train_cost) <= STALL_STEPS:
        return False
    old, new = np.asarray(train_cost[-1 - STALL_STEPS], float), np.asarray(train_cost[-1], float)
    both = np.isfinite(old) & np.isfinite(new)
    old, new = np.where(both, old, 1.0), np.where(both, new, 1.0)
    gain = (old - new) / np.maximum(np.abs(old), 1e-300)
    return bool(np.all(~both | (gain <= STALL_RTOL)))


def polish(judge: Callable, theta: np.ndarray, budget: int, sigma: float, batch: int, seed: int):
    """A local CMA-ES (:class:`tuning.cma.CMA`) from ``theta`` with step ``sigma`` for ``budget`` evaluations.

    Gauss-Newton steps stall where the hard-limit cost has a kink: the clip at
    u_max makes it piecewise smooth, with a corner wherever a sample enters or
    leaves saturation, and the minimum of the best basin often lies along such
    corners (a V in every coordinate, descending only along the crease).  A
    search that ranks samples needs no derivative there.  ``judge``: thetas
    (batch, P) -> (costs, feasible), as for :func:`explore`, or (costs, feasible,
    reported costs); samples are ranked with the constraints met first, then by
    the first, and the best is returned with the last.  Whole generations only (the
    budget is rounded down to a multiple of the population).  Returns (best
    (theta, cost, feasible, ranking cost) of the best sample, history dict of cumulative evaluations,
    the best sample's (reported) cost so far and step size after each generation), or (None, history) when the budget
    is less than one generation.  ``theta`` itself is not re-evaluated: the caller
    compares the best sample with it.
    """
    popsize = batch * -(-POLISH_POPSIZE // batch)
    es = CMA(theta, sigma, popsize, seed)
    best = None
    hist = {"evaluations": [], "best_cost": [], "sigma": []}
    for g in range(budget // popsize):
        x = es.ask()
        c, ok, *rest = judge_in_chunks(judge, x, batch)
        reported = rest[0] if rest else c
        rank = np.empty(popsize)
        rank[feasible_first(c, ok)] = np.arange(popsize)
        es.tell(x, rank)  # CMA-ES uses only the ranks
        j = int(np.argmin(rank))
        if best is None or (not best[2], best[3]) > (not ok[j], c[j]):
            best = (x[j].copy(), float(reported[j]), bool(ok[j]), float(c[j]))
        hist["evaluations"].append((g + 1) * popsize)
        hist["best_cost"].append(best[1])
        hist["sigma"].append(es.sigma)
    return best, hist


def restarts(cfg, h: dict, it: int, thetas: np.ndarray):
    """The LM starts to restart after step ``it``, and where: ``(indices, new thetas)``, or None
    (``cfg``: the run's TuneConfig, read for ``seed`` and ``restart_sigma``).

    A start restarts when it has stalled (its objective fell by at most
    RESTART_RTOL of itself over the last ``lm.STALL_STEPS - 1`` steps) while it
    trails the best start by more than RESTART_TRAIL: the steps it has left
    would be spent in a basin already worse than the best one.  It restarts at
    the best start's point plus a normal perturbation of std ``cfg.restart_sigma``
    (log-gain units), so its steps search the neighbouring basins of the best
    one, which on the hard-saturation cost are split by creases that the steps
    cannot cross.  The best start itself is never moved, and a start restarted
    less than ``lm.STALL_STEPS`` steps ago is left to descend.  Decided from the
    history alone (the random numbers from ``(cfg.seed, it)``), so a resumed run
    restarts the same starts at the same points.  Records ``[it, start]`` in
    ``h["restarts"]``.
    """
    tc = np.asarray(h["train_cost"], float)
    tc = np.where(np.isfinite(tc), tc, np.inf)
    last = np.zeros(tc.shape[1], int)  # the step after which each start last restarted (0: never)
    for i, j in h.setdefault("restarts", []):
        last[j] = i
    k = STALL_STEPS - 1
    cur = tc[-1]
    best = int(np.argmin(cur))
    chosen = [j for j in range(tc.shape[1])
              if j != best and it - last[j] > k and len(tc) > k
              and tc[-1 - k, j] - cur[j] <= RESTART_RTOL * abs(tc[-1 - k, j])
              and cur[j] > (1 + RESTART_TRAIL) * cur[best]]
    if not chosen:
        return None
    rng = np.random.default_rng([cfg.seed, it])
    th = np.array(thetas, float)
    th[chosen] = th[best] + cfg.restart_sigma * rng.normal(size=(len(chosen), th.shape[1]))
    h["restarts"] += [[it, j] for j in chosen]
    return chosen, th


RESTART_RTOL = 1e-3  # a start has stalled when its objective fell by at most this share over STALL_STEPS - 1 steps
RESTART_TRAIL = 0.01  # and trails when it is more than this share above the best start's
