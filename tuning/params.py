"""Gain parametrisation for tuning: unconstrained theta <-> positive gains.

theta holds log-gains, so every gain stays positive whatever step the
optimiser takes.  Gains are shared by all joints (one kp, kv, ki) or per joint.
With ``routh=True`` the integral gain is ki = s(theta_ki) * (B + kv) kp / J,
s the logistic function: the Routh condition (3.4-62) of the decoupled joint
model holds by construction.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm import Gains
from jaxarm.analysis import routh_ki_bound

NAMES = ("kp", "kv", "ki")


class GainSpace(NamedTuple):
    tuned: tuple  # which of NAMES are tuned (the rest stay at `fixed`)
    n_joints: int
    per_joint: bool
    fixed: Gains  # values of the gains that are not tuned
    routh: bool = False
    J: tuple = (1.0, 1.0)  # decoupled joint model, for the Routh bound
    B: tuple = (0.0, 0.0)

    @property
    def width(self) -> int:
        return self.n_joints if self.per_joint else 1

    @property
    def size(self) -> int:
        return len(self.tuned) * self.width


def _ki_bound(space, kp, kv):
    b = routh_ki_bound(jnp.asarray(space.J), jnp.asarray(space.B), kp, kv)
    return b if space.per_joint else jnp.min(b)


def to_gains(theta, space: GainSpace) -> Gains:
    w = space.width
    parts = {name: theta[i * w:(i + 1) * w] for i, name in enumerate(space.tuned)}
    vals = {}
    for name in ("kp", "kv"):
        vals[name] = jnp.exp(parts[name]) if name in parts else jnp.asarray(getattr(space.fixed, name))
    if "ki" in parts:
        if space.routh:
            vals["ki"] = jax.nn.sigmoid(parts["ki"]) * _ki_bound(space, vals["kp"], vals["kv"])
        else:
            vals["ki"] = jnp.exp(parts["ki"])
    else:
        vals["ki"] = jnp.asarray(space.fixed.ki)
    if not space.per_joint:
        vals = {k: v[0] if v.ndim == 1 and v.shape[0] == 1 else v for k, v in vals.items()}
    return Gains(**vals)


def from_gains(gains: Gains, space: GainSpace) -> np.ndarray:
    """theta for ``gains``; raises ValueError for gains outside the space."""
    out = []
    for name in space.tuned:
        v = np.broadcast_to(np.asarray(getattr(gains, name), float), (space.n_joints,))
        v = v if space.per_joint else v[:1]
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"{name} must be in (0, inf) to be tuned (got {v.tolist()})")
        if name == "ki" and space.routh:
            kp = np.broadcast_to(np.asarray(gains.kp, float), (space.n_joints,))
            kv = np.broadcast_to(np.asarray(gains.kv, float), (space.n_joints,))
            bound = np.asarray(routh_ki_bound(np.asarray(space.J), np.asarray(space.B), kp, kv))
            bound = bound if space.per_joint else np.min(bound, keepdims=True)
            frac = v / bound
            if np.any(frac >= 1):
                raise ValueError(
                    f"ki must be below the Routh bound (3.4-62) {bound.tolist()} with routh on (got {v.tolist()})"
                )
            out.append(np.log(frac) - np.log1p(-frac))
        else:
            out.append(np.log(v))
    return np.concatenate(out) if out else np.zeros(0)


def as_dict(gains: Gains) -> dict:
    """Plain floats or lists, for JSON."""
    return {k: np.asarray(getattr(gains, k), float).tolist() for k in NAMES}
