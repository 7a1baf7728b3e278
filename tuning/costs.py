"""Tracking-error costs computed from a rollout's running sums.

A cost is one scalar per rollout: the error term summed over joints, plus
optional effort and torque-limit terms.  A rollout that diverged (see
:mod:`jaxarm.rollout`) gets ``DIVERGED_COST`` on top of its (finite) sums, so
no NaN or inf ever reaches an optimiser.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

ERROR_TERMS = ("mse", "ise", "itae", "max_abs")
DIVERGED_COST = 1e6


class CostSpec(NamedTuple):
    """kind: one of ERROR_TERMS; weights multiply the time-averaged terms."""

    kind: str = "mse"
    effort_weight: float = 0.0  # times mean u_applied^2 (per joint, summed)
    torque_weight: float = 0.0  # times mean (|u_cmd| - u_max)_+^2: commanding past the limit
    tv_weight: float = 0.0  # times the applied torque's variation per second (summed over joints)


def validate(spec: CostSpec) -> CostSpec:
    if spec.kind not in ERROR_TERMS:
        raise ValueError(f"cost must be one of {ERROR_TERMS} (got {spec.kind!r})")
    for k in ("effort_weight", "torque_weight", "tv_weight"):
        v = getattr(spec, k)
        if not (v >= 0 and v < float("inf")):
            raise ValueError(f"{k} must be in [0, inf) (got {v})")
    return spec


def error_term(summary, kind: str):
    """The error part of the cost, per joint."""
    if kind == "mse":
        return summary.ise / jnp.maximum(summary.window_time, 1e-12)
    if kind == "ise":
        return summary.ise
    if kind == "itae":
        return summary.itae
    if kind == "max_abs":
        return summary.max_abs_error
    raise ValueError(f"cost must be one of {ERROR_TERMS} (got {kind!r})")


def cost(summary, spec: CostSpec, duration: float):
    """Scalar cost of one rollout; finite for every input."""
    c = jnp.sum(error_term(summary, spec.kind))
    if spec.effort_weight:
        c = c + spec.effort_weight * jnp.sum(summary.effort) / duration
    if spec.torque_weight:
        c = c + spec.torque_weight * jnp.sum(summary.excess) / duration
    if spec.tv_weight:
        c = c + spec.tv_weight * jnp.sum(summary.torque_variation)
    c = jnp.where(jnp.isfinite(c), c, DIVERGED_COST)
    return c + jnp.where(summary.diverged, DIVERGED_COST, 0.0)


def reported_cost(summary, spec: CostSpec, duration: float) -> float:
    """:func:`cost` of one rollout's Summary as a float, by one compiled program per spec and horizon
    (the reports call it on many summaries; eagerly each of its operations would be its own program)."""
    return float(_cost_jit(summary, spec, float(duration)))


_cost_jit = jax.jit(cost, static_argnums=(1, 2))
