"""Desired trajectories: ``traj(t) -> Reference(q, qdot, qddot)``.

Each trajectory is a pytree (its numbers can be traced or vmapped); a new one
needs only ``__call__`` and ``n_joints``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import check_finite, check_positive, pytree_dataclass


class Reference(NamedTuple):
    q: Any
    qdot: Any
    qddot: Any


def _vec(x):
    return jnp.atleast_1d(jnp.asarray(x))


def _same_length(**named):
    lengths = {k: np.size(v) for k, v in named.items()}
    n = max(lengths.values())
    for k, v in lengths.items():
        if v not in (1, n):
            raise ValueError(f"{k} must be a scalar or have {n} elements (got {v})")


@pytree_dataclass
class Sinusoid:
    """q_d = offset + amplitude sin(2 pi t / period + phase), per joint.

    The default is the book's trajectory (Example 3.4-1):
    q1d = 0.1 sin(2 pi t / 2), q2d = 0.1 cos(2 pi t / 2).
    """

    amplitude: Any = (0.1, 0.1)
    period: float = 2.0
    phase: Any = (0.0, np.pi / 2)
    offset: Any = (0.0, 0.0)

    def __post_init__(self):
        check_positive("period", self.period)
        for k in ("amplitude", "phase", "offset"):
            check_finite(k, getattr(self, k))
        _same_length(amplitude=self.amplitude, phase=self.phase, offset=self.offset)

    @property
    def n_joints(self):
        return max(np.size(self.amplitude), np.size(self.phase), np.size(self.offset))

    def __call__(self, t):
        w = 2 * jnp.pi / self.period
        a, ph, off = _vec(self.amplitude), _vec(self.phase), _vec(self.offset)
        s, c = jnp.sin(w * t + ph), jnp.cos(w * t + ph)
        return Reference(off + a * s, a * w * c, -a * w**2 * s)


@pytree_dataclass
class SetPoint:
    """A step from ``q_initial`` to ``q_final`` at ``t_step``; q_d' = q_d'' = 0."""

    q_final: Any = (0.5, 0.5)
    q_initial: Any = (0.0, 0.0)
    t_step: float = 0.0

    def __post_init__(self):
        for k in ("q_final", "q_initial", "t_step"):
            check_finite(k, getattr(self, k))
        check_positive("t_step", self.t_step, allow_zero=True)
        _same_length(q_final=self.q_final, q_initial=self.q_initial)

    @property
    def n_joints(self):
        return max(np.size(self.q_final), np.size(self.q_initial))

    def __call__(self, t):
        qf, q0 = _vec(self.q_final), _vec(self.q_initial)
        q = jnp.where(t >= self.t_step, qf, q0) * jnp.ones_like(qf + q0)
        z = jnp.zeros_like(q)
        return Reference(q, z, z)


@pytree_dataclass
class Quintic:
    """Point-to-point move with zero velocity and acceleration at both ends.

    q_d = q0 + (qf - q0)(10 s^3 - 15 s^4 + 6 s^5), s = (t - t0)/duration,
    held at q0 before t0 and at qf after t0 + duration.
    """

    q0: Any = (0.0, 0.0)
    qf: Any = (0.5, 0.5)
    duration: float = 1.0
    t0: float = 0.0

    def __post_init__(self):
        for k in ("q0", "qf", "t0"):
            check_finite(k, getattr(self, k))
        check_positive("duration", self.duration)
        check_positive("t0", self.t0, allow_zero=True)
        _same_length(q0=self.q0, qf=self.qf)

    @property
    def n_joints(self):
        return max(np.size(self.q0), np.size(self.qf))

    def __call__(self, t):
        q0, qf = _vec(self.q0), _vec(self.qf)
        T = self.duration
        s = jnp.clip((t - self.t0) / T, 0.0, 1.0)
        inside = jnp.logical_and(t > self.t0, t < self.t0 + T)
        d = qf - q0
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        return Reference(q0 + d * pos, jnp.where(inside, d * vel, 0.0), jnp.where(inside, d * acc, 0.0))
