"""Gain schedules: gains that are smooth functions of the joint configuration.

A schedule wraps any law of the PD/PID family (:func:`scheduled`).  Each gain of joint j is
its base value times the exponential of a weighted sum of basis functions of the measured
joint positions:

    log k_j(q) = log k_j + sum_b W[j, b] phi_b(q),       k in (kp, kv, ki)

so every gain stays positive whatever the weights, and with all weights 0 (or a basis with
no functions) the law is the wrapped law with its per-joint gains, exactly.  The basis is
additive over the scheduling joints (:class:`FourierBasis`: cos and sin of k q_i for each
scheduling joint i and harmonic k = 1..K), so its size grows as n_sched * 2K, not as a
tensor product's K^n_sched.  The inertia of a serial arm with a fixed base never depends on
its first joint, so the default scheduling joints are all but the first.

The law's parameters are a :class:`Schedule` pytree -- the wrapped law's parameters (whose
:class:`~jaxarm.controllers.Gains` are the base gains) and the three weight matrices -- so
the tuner tunes and vmaps a schedule as it does per-joint gains.  The analysis evaluates a
schedule at each configuration it linearises the arm about (``Controller.gains_at``): the
margins of a scheduled loop are those of the frozen loop at every configuration, and
:func:`jaxarm.analysis.schedule_check` bounds what the gains' variation along the motion
adds to that.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import pytree_dataclass
from jaxarm.controllers import Controller, Gains, gains_of, resolve_params
from jaxarm.trig import sincos

__all__ = ["FourierBasis", "Schedule", "scheduled", "schedule_of", "gains_at", "log_gain_rates", "WEIGHTS"]

WEIGHTS = ("kp_weights", "kv_weights", "ki_weights")


@dataclasses.dataclass(frozen=True)
class FourierBasis:
    """cos(2 pi k q_i / period) and sin(2 pi k q_i / period) for each scheduling joint i and k = 1..harmonics.

    ``joints``: the scheduling joints (0-based indices; None: every joint but the first);
    ``period``: of each function in q (2 pi: an angle's; set it to a prismatic joint's travel).
    ``harmonics=0`` is the constant schedule: no functions, the per-joint gains."""

    harmonics: int = 2
    joints: Optional[tuple] = None
    period: float = 2 * math.pi

    def __post_init__(self):
        if isinstance(self.harmonics, bool) or int(self.harmonics) != self.harmonics or not 0 <= self.harmonics <= 16:
            raise ValueError(f"harmonics must be a whole number in [0, 16] (got {self.harmonics!r})")
        object.__setattr__(self, "harmonics", int(self.harmonics))
        if self.joints is not None:
            joints = tuple(int(j) for j in self.joints)
            if any(j < 0 for j in joints) or len(set(joints)) != len(joints):
                raise ValueError(f"joints must be distinct joint indices >= 0 (got {self.joints!r})")
            object.__setattr__(self, "joints", joints)
        if not (isinstance(self.period, (int, float)) and math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period must be a number in (0, inf) (got {self.period!r})")

    def scheduling_joints(self, n: int) -> tuple:
        joints = tuple(range(1, n)) if self.joints is None else self.joints
        if any(j >= n for j in joints):
            raise ValueError(f"joints: {joints} name a joint outside the arm's {n} (accepted: 0 .. {n - 1})")
        return joints

    def size(self, n: int) -> int:
        """Number of basis functions for an n-joint arm."""
        return len(self.scheduling_joints(n)) * 2 * self.harmonics

    def features(self, q):
        """phi(q) (m,): for each scheduling joint, cos(w q), ..., cos(K w q), sin(w q), ..., sin(K w q)."""
        q = jnp.asarray(q)
        joints = self.scheduling_joints(q.shape[-1])
        if not joints or not self.harmonics:
            return jnp.zeros(q.shape[:-1] + (0,), q.dtype)
        k = jnp.arange(1, self.harmonics + 1, dtype=q.dtype) * (2 * math.pi / self.period)
        x = q[..., list(joints), None] * k  # (..., n_sched, K)
        s, c = sincos(x)  # the arm's own sin and cos (jaxarm.trig): the rollout's loops stay vectorised
        return jnp.concatenate([c, s], axis=-1).reshape(q.shape[:-1] + (-1,))


@pytree_dataclass
class Schedule:
    """Parameters of a scheduled law: the wrapped law's (``gains``: its Gains are the base gains, per joint) and
    the weights (n, m) of the log-gains on the basis, one matrix per gain."""

    gains: Any
    kp_weights: Any
    kv_weights: Any
    ki_weights: Any


def schedule_of(params) -> Optional[Schedule]:
    """The :class:`Schedule` inside a parameter pytree (itself if it is one); None if it holds none."""
    if isinstance(params, Schedule):
        return params
    found = [x for x in jax.tree.leaves(params, is_leaf=lambda x: isinstance(x, Schedule)) if isinstance(x, Schedule)]
    return found[0] if found else None


def _scaled(gains: Gains, basis: FourierBasis, weights, q) -> Gains:
    phi = basis.features(q).astype(jnp.result_type(float, q))
    n = q.shape[-1]
    out = {}
    for name, W in zip(("kp", "kv", "ki"), weights):
        k = jnp.broadcast_to(jnp.asarray(getattr(gains, name), phi.dtype), (n,))
        out[name] = k * jnp.exp(jnp.asarray(W, phi.dtype) @ phi)  # log k_j(q) = log k_j + W_j . phi(q)
    return Gains(**out)


def _at(params: Schedule, basis: FourierBasis, q):
    """The wrapped law's parameters with their Gains evaluated at configuration q."""
    weights = (params.kp_weights, params.kv_weights, params.ki_weights)
    return jax.tree.map(lambda x: _scaled(x, basis, weights, q) if isinstance(x, Gains) else x, params.gains,
                        is_leaf=lambda x: isinstance(x, Gains))


def gains_at(basis: FourierBasis, params: Schedule, qs) -> Gains:
    """The gains of the schedule ``params`` at configurations ``qs`` (..., n): a Gains of (..., n) arrays."""
    qs = jnp.asarray(qs)
    flat = qs.reshape(-1, qs.shape[-1])
    g = jax.vmap(lambda q: gains_of(_at(params, basis, q)))(flat)
    return jax.tree.map(lambda a: a.reshape(qs.shape), g)


def log_gain_rates(basis: FourierBasis, params: Schedule, q, qdot) -> Gains:
    """d log k / dt = W dphi/dq q' per joint (the schedule's dK/dq q' relative to K), 1/s, at (q, q')."""
    weights = (params.kp_weights, params.kv_weights, params.ki_weights)
    q, qdot = jnp.asarray(q), jnp.asarray(qdot, jnp.result_type(q))
    _, dphi = jax.jvp(basis.features, (q,), (qdot,))
    return Gains(*(jnp.asarray(W, dphi.dtype) @ dphi for W in weights))


def _weights(n, m):
    return np.zeros((n, m))  # float64 on the host: the leaf takes the dtype of the computation it enters


@functools.cache
def scheduled(controller: Controller, basis: FourierBasis, n_joints: int) -> Controller:
    """``controller`` with its gains scheduled on ``basis`` over the measured joint positions of an
    ``n_joints`` arm; its parameters are a :class:`Schedule` (given only the wrapped law's, the weights are 0).

    The law's linear-loop model is the wrapped law's, at the gains of each configuration."""
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must be a jaxarm Controller (got {type(controller).__name__})")
    if not isinstance(basis, FourierBasis):
        raise TypeError(f"basis must be a jaxarm FourierBasis (got {type(basis).__name__})")
    if isinstance(n_joints, bool) or int(n_joints) != n_joints or n_joints < 1:
        raise ValueError(f"n_joints must be a whole number >= 1 (got {n_joints!r})")
    n = int(n_joints)
    m = basis.size(n)
    if controller.params is not None and gains_of(controller.params) is None:
        raise ValueError(f"law {controller.name!r}: a schedule needs a law whose parameters hold Gains")

    def lift(p):
        inner = resolve_params(controller, p)
        return Schedule(inner, _weights(n, m), _weights(n, m), _weights(n, m))

    def step(params, state, plant, obs, ref, dt):
        return controller.step(_at(params, basis, obs.q), state, plant, obs, ref, dt)

    return Controller(controller.init, step, f"{controller.name}+schedule({basis.harmonics})",
                      integrating=controller.integrating, params=lift(controller.params or Gains()), lift=lift,
                      loop_model=controller.loop_model, loop_gains=controller.loop_gains,
                      gains_at=functools.partial(gains_at, basis), basis=basis)
