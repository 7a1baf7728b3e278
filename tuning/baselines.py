"""Gradient-free baselines over the same log-gain parametrisation and the same cost.

All of them judge gains on the hard-saturation model with batched rollouts,
inside the box theta0 +- ``span`` (log units: a factor e^span, 20 for the
default 3, either way).  The cost is ``objective`` (thetas (B, P) -> costs (B,)),
by default the configured loop's cost (``problem.final``); pass
:func:`problem_objective` for the whole problem (scenario set and constraint
penalty).  Each returns a :class:`SearchResult` with the best theta, its
cost and the best-so-far cost after every batch of evaluations.
"""

from __future__ import annotations

import time
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from tuning.cma import CMA
from tuning.problem import Problem, batched_cost, objective as problem_cost


class SearchResult(NamedTuple):
    theta: np.ndarray
    cost: float
    rollouts: list  # cumulative rollouts after each batch
    best_cost: list  # best cost so far after each batch
    seconds: list  # cumulative wall time (after compilation) after each batch


def _box(problem: Problem, span: float):
    t0 = np.asarray(problem.theta0, float)
    return t0 - span, t0 + span


def problem_objective(problem: Problem) -> Callable:
    """thetas -> the problem's whole objective on the hard-limit model: the scenario set's aggregate
    plus the constraint penalty (what the tuner minimises, with train_saturation "hard")."""
    return jax.jit(jax.vmap(problem_cost(problem.final_set, problem.space, problem.spec, problem.constraints)))


class _Evaluator:
    """Batched hard-model cost with bookkeeping; compiled once per batch size."""

    def __init__(self, problem: Problem, objective: Optional[Callable] = None):
        self.fn = batched_cost(problem.final, problem.space, problem.spec) if objective is None else objective
        self.dtype = jnp.float64 if problem.final.dtype == "float64" else jnp.float32
        self.best_theta, self.best = None, np.inf
        self.rollouts, self.best_costs, self.seconds = [], [], []
        self.n, self.elapsed = 0, 0.0
        self._warm = set()

    def warm(self, batch: int, dim: int):
        if batch not in self._warm:
            self.fn(jnp.zeros((batch, dim), self.dtype)).block_until_ready()
            self._warm.add(batch)

    def __call__(self, thetas: np.ndarray, count: Optional[int] = None) -> np.ndarray:
        """Cost of each row; only the first ``count`` rows count as rollouts (the rest is padding)."""
        count = thetas.shape[0] if count is None else count
        self.warm(thetas.shape[0], thetas.shape[1])
        t0 = time.perf_counter()
        c = np.asarray(self.fn(jnp.asarray(thetas, self.dtype)))
        self.elapsed += time.perf_counter() - t0
        c = np.where(np.isfinite(c), c, np.inf)[:count]
        i = int(np.argmin(c))
        if c[i] < self.best:
            self.best, self.best_theta = float(c[i]), np.asarray(thetas[i])
        self.n += count
        self.rollouts.append(self.n)
        self.best_costs.append(self.best)
        self.seconds.append(self.elapsed)
        return c

    def result(self) -> SearchResult:
        return SearchResult(self.best_theta, self.best, self.rollouts, self.best_costs, self.seconds)


def grid_search(problem: Problem, per_axis: int, span: float = 3.0, batch: int = 512,
                objective: Optional[Callable] = None) -> SearchResult:
    """Every point of a per_axis^P log-spaced grid over the box."""
    if per_axis < 2:
        raise ValueError(f"per_axis must be >= 2 (got {per_axis})")
    lo, hi = _box(problem, span)
    axes = [np.linspace(a, b, per_axis) for a, b in zip(lo, hi)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(lo))
    ev = _Evaluator(problem, objective)
    for i in range(0, len(pts), batch):
        chunk = pts[i:i + batch]
        pad = np.repeat(chunk[-1:], batch - len(chunk), 0)  # one compiled batch size
        ev(np.concatenate([chunk, pad]), count=len(chunk))
    return ev.result()


def random_search(problem: Problem, budget: Optional[int] = None, seconds: Optional[float] = None,
                  span: float = 3.0, batch: int = 256, seed: int = 0,
                  objective: Optional[Callable] = None) -> SearchResult:
    """Uniform samples in the box until ``budget`` rollouts or ``seconds`` of evaluation."""
    if (budget is None) == (seconds is None):
        raise ValueError("give exactly one of budget or seconds")
    lo, hi = _box(problem, span)
    rng = np.random.default_rng(seed)
    ev = _Evaluator(problem, objective)
    ev(np.asarray(problem.theta0)[None].repeat(batch, 0), count=1)  # the starting gains are a sample too
    while (budget is not None and ev.n < budget) or (seconds is not None and ev.elapsed < seconds):
        count = batch if budget is None else min(batch, budget - ev.n)
        ev(rng.uniform(lo, hi, size=(batch, len(lo))), count=count)
    return ev.result()


def cma_es(problem: Problem, budget: Optional[int] = None, seconds: Optional[float] = None,
           popsize: int = 16, sigma0: float = 0.7, span: float = 3.0, seed: int = 0,
           objective: Optional[Callable] = None) -> SearchResult:
    """(mu/mu_w, lambda)-CMA-ES (Hansen's standard settings) from theta0, clipped to the box.  With ``budget``
    the last generation is cut to the evaluations left (only those count, and the best is taken among them), so
    the budget is kept to the rollout."""
    if (budget is None) == (seconds is None):
        raise ValueError("give exactly one of budget or seconds")
    lo, hi = _box(problem, span)
    es = CMA(problem.theta0, sigma0, popsize, seed, lo, hi)
    return ask_tell(_Evaluator(problem, objective), es.ask, es.tell, budget, seconds)


def ask_tell(ev: _Evaluator, ask: Callable, tell: Callable, budget: Optional[int] = None,
             seconds: Optional[float] = None) -> SearchResult:
    """An ask/tell search run through the evaluator ``ev`` until ``budget`` rollouts or ``seconds`` of
    evaluation: ``ask()`` -> samples (popsize, P), ``tell(samples, costs)``.  With a budget the last generation
    is cut to the evaluations left (only they count) and not told."""
    while (budget is not None and ev.n < budget) or (seconds is not None and ev.elapsed < seconds):
        x = np.asarray(ask())
        count = len(x) if budget is None else min(len(x), budget - ev.n)
        c = ev(x, count=count)
        if count < len(x):
            break
        tell(x, c)
    return ev.result()
