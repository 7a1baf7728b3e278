"""The tuner's parameter space: unconstrained theta <-> the law's parameter pytree.

A :class:`ParamSpace` is built from a template -- the law's parameters with
every value the run starts from (:class:`jaxarm.Gains`, or a wrapper's
pytree around them such as :class:`jaxarm.BackCalculation`) -- and the list of
leaves that are tuned, each with its transform:

- ``log``: a positive parameter is exp(theta), so it stays positive whatever
  step the optimiser takes (the gains, a tracking time);
- ``logistic``: a bounded one is lo + (hi - lo) s(theta), s the logistic
  function (an observer pole alpha in [0, 1], a derivative filter N in [1, 100]);
- ``routh``: ki = s(theta) (B + kv) kp / J, so the Routh condition (3.4-62) of
  the decoupled joint model holds by construction;
- ``linear``: the parameter is theta itself, reshaped to the template's shape (a gain
  schedule's weight matrices on log-gains, :class:`jaxarm.Schedule`).

Gains are shared by all joints (one theta entry each) or per joint (n entries).
Leaves are named by their last key (``kp``, ``tracking_time``, ``alpha``, ...).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm import Gains, gains_of
from jaxarm.analysis import routh_ki_bound

NAMES = ("kp", "kv", "ki")
TRANSFORMS = ("log", "logistic", "routh", "linear")


class Leaf(NamedTuple):
    name: str  # the leaf's last key in the template
    transform: str  # one of TRANSFORMS
    lo: float = 0.0  # logistic bounds
    hi: float = 1.0


class ParamSpace(NamedTuple):
    template: Any  # the law's parameters: the values of everything, the starting values of what is tuned
    leaves: tuple  # the tuned Leafs, in theta order
    n_joints: int
    per_joint: bool  # gains: one entry per joint (else one for all joints)
    J: tuple = (1.0, 1.0)  # decoupled joint model, for the Routh bound
    B: tuple = (0.0, 0.0)

    @property
    def tuned(self) -> tuple:
        return tuple(leaf.name for leaf in self.leaves)

    def width(self, name: str) -> int:
        if name in NAMES:
            return self.n_joints if self.per_joint else 1
        return int(np.size(_value(self.template, name)))

    @property
    def size(self) -> int:
        return sum(self.width(leaf.name) for leaf in self.leaves)


# law parameters beyond the gains that a run can tune (TuneConfig.also_tune), with their transforms
EXTRA_LEAVES = {
    "tracking_time": Leaf("tracking_time", "log"),  # back-calculation T_t, s
    "alpha": Leaf("alpha", "logistic", 0.0, 1.0),  # observer-polynomial pole
    "N": Leaf("N", "logistic", 1.0, 100.0),  # digital PID derivative filter
    # a gain schedule's weights on the log-gains (jaxarm.Schedule), (n, m) each
    "kp_weights": Leaf("kp_weights", "linear"),
    "kv_weights": Leaf("kv_weights", "linear"),
    "ki_weights": Leaf("ki_weights", "linear"),
}


def gain_space(template, tuned, n_joints, per_joint, *, routh=False, J=(1.0, 1.0), B=(0.0, 0.0), extra=()):
    """The usual space: the gains in ``tuned`` (log, or routh for ki) and the ``extra`` Leafs after them."""
    leaves = tuple(Leaf(k, "routh" if (k == "ki" and routh) else "log") for k in tuned) + tuple(extra)
    return ParamSpace(template, leaves, n_joints, per_joint, tuple(J), tuple(B))


def _name(path) -> str:
    key = path[-1]
    return str(getattr(key, "name", getattr(key, "key", getattr(key, "idx", key))))


def _value(params, name):
    """A leaf of ``params`` by name; the gains are looked up in the Gains inside."""
    if name in NAMES:
        g = gains_of(params)
        return None if g is None else getattr(g, name)
    if hasattr(params, name):
        return getattr(params, name)
    inner = getattr(params, "gains", None)  # a wrapper's parameters hold the wrapped law's as .gains
    return None if inner is None or inner is params else _value(inner, name)


def _ki_bound(space, kp, kv):
    b = routh_ki_bound(jnp.asarray(space.J), jnp.asarray(space.B), kp, kv)
    return b if space.per_joint else jnp.min(b)


def to_params(theta, space: ParamSpace):
    """The law's parameter pytree at ``theta`` (differentiable)."""
    parts, i = {}, 0
    for leaf in space.leaves:
        w = space.width(leaf.name)
        parts[leaf.name] = theta[i:i + w]
        i += w
    vals = {}
    for leaf in space.leaves:
        x = parts[leaf.name]
        if leaf.transform == "log":
            vals[leaf.name] = jnp.exp(x)
        elif leaf.transform == "logistic":
            vals[leaf.name] = leaf.lo + (leaf.hi - leaf.lo) * jax.nn.sigmoid(x)
        elif leaf.transform == "linear":
            vals[leaf.name] = x.reshape(np.shape(_value(space.template, leaf.name)))
    for leaf in space.leaves:
        if leaf.transform == "routh":
            kp = vals.get("kp", jnp.asarray(_value(space.template, "kp")))
            kv = vals.get("kv", jnp.asarray(_value(space.template, "kv")))
            vals[leaf.name] = jax.nn.sigmoid(parts[leaf.name]) * _ki_bound(space, kp, kv)
    linear = {leaf.name for leaf in space.leaves if leaf.transform == "linear"}
    vals = {k: (v[0] if k not in linear and v.ndim == 1 and v.shape[0] == 1 and space.width(k) == 1 else v)
            for k, v in vals.items()}

    def put(path, old):
        name = _name(path)
        return vals[name] if name in vals else jnp.asarray(old)

    return jax.tree_util.tree_map_with_path(put, space.template)


def from_params(params, space: ParamSpace) -> np.ndarray:
    """theta of ``params`` (the law's pytree, or just its Gains); ValueError for values outside the space."""
    out = []
    for leaf in space.leaves:
        v = _value(params, leaf.name)
        if v is None:
            v = _value(space.template, leaf.name)
        w = space.width(leaf.name)
        v = np.broadcast_to(np.asarray(v, float), (space.n_joints,) if leaf.name in NAMES else np.shape(v))
        v = np.ravel(v[:w] if leaf.name in NAMES else v)
        if leaf.transform == "linear":
            if not np.all(np.isfinite(v)) or v.size != w:
                raise ValueError(f"{leaf.name} must be {w} finite numbers to be tuned (got {v.tolist()})")
            out.append(v)
            continue
        if leaf.transform == "logistic":
            frac = (v - leaf.lo) / (leaf.hi - leaf.lo)
            if not np.all((frac > 0) & (frac < 1)):
                raise ValueError(f"{leaf.name} must be in ({leaf.lo:g}, {leaf.hi:g}) to be tuned (got {v.tolist()})")
            out.append(np.log(frac) - np.log1p(-frac))
            continue
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"{leaf.name} must be in (0, inf) to be tuned (got {v.tolist()})")
        if leaf.transform == "routh":
            kp = np.broadcast_to(np.asarray(_value(params, "kp"), float), (space.n_joints,))
            kv = np.broadcast_to(np.asarray(_value(params, "kv"), float), (space.n_joints,))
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
    """The gains inside a parameter pytree as plain floats or lists, for JSON."""
    gains = gains_of(gains)
    return {k: np.asarray(getattr(gains, k), float).tolist() for k in NAMES}


def law_params(params, integrating: bool = True) -> dict:
    """The law's parameters other than the gains (a wrapper's tracking time, pole, a schedule's weights, ...),
    for JSON.  With ``integrating`` false (a PD law) a schedule's ki weights, which such a law never reads
    and the tuner never moves, are left out."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        name = _name(path)
        if name not in NAMES and (integrating or name != "ki_weights"):
            out[name] = np.asarray(leaf, float).tolist()
    return out
