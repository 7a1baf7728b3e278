"""Scenario sets: one objective over several versions of the loop, in one jitted, vmapped call.

A :class:`Scenario` names the changes from the configured loop: payload, link
masses, friction, sensor quantisation, noise and delay, the noise
realisation, control period, torque limit, trajectory amplitude.  Each
becomes a :class:`jaxarm.Simulation` through the tuner's one builder
(:func:`tuning.build.build_simulation`); scenarios whose simulations share
a structure (the same control period, sensor layout, ...) are stacked leaf by
leaf and evaluated by one ``vmap``, so a set of S scenarios over B gain sets
is a batch of S x B rollouts, not S programs.

Aggregation over the per-scenario costs c_1..c_S (weights w, normalised):
``mean`` (sum w c), ``worst`` (max c) or ``cvar`` at level alpha (the mean
of the worst ceil((1 - alpha) S) costs: alpha = 0 is the plain mean, alpha
-> 1 the worst case).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from tuning import arms
from tuning.build import build_simulation
from tuning.options import SCENARIO_KEYS, canonical

ENCODER_QUANTUM = 2 * math.pi / 2**16  # a 16-bit encoder
# The book problem's default set: the nominal loop, a lighter payload, a 16-bit encoder with
# noise on position and rate, and one sample of measurement delay.  (A heavier payload is not
# in it: the book's trajectory already needs 34.5 of joint 1's 35 N m, and +5 % needs 35.7.)
DEFAULT_SET = (
    {"name": "nominal"},
    {"name": "payload -20 %", "payload": -0.2},
    {"name": "encoder + noise", "quantum": ENCODER_QUANTUM, "noise_std": 2e-5, "rate_noise_std": 2e-3,
     "noise_seed": 1},
    {"name": "1-sample delay", "delay": 1},
)


def validate_scenarios(items, cfg) -> list:
    """Check a list of scenario tables; returns them with names filled in."""
    if not isinstance(items, list) or not items:
        raise ValueError("scenarios must be a non-empty list of tables (TOML [[scenarios]])")
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise ValueError(f"scenarios[{i}] must be a table of keys {sorted(SCENARIO_KEYS)} (got {item!r})")
        item = {canonical(k, f"scenarios[{i}]"): v for k, v in item.items()}
        unknown = sorted(set(item) - set(SCENARIO_KEYS))
        if unknown:
            raise ValueError(f"scenarios[{i}]: unknown key(s) {unknown}; known keys are {sorted(SCENARIO_KEYS)}")
        item = {"name": f"scenario {i}", **item}
        for k, v in item.items():
            kind = SCENARIO_KEYS[k][0]
            ok = (isinstance(v, str) if kind is str else
                  isinstance(v, list) if kind is list else
                  isinstance(v, int) and not isinstance(v, bool) if kind is int else
                  isinstance(v, (int, float)) and not isinstance(v, bool))
            if not ok:
                raise ValueError(f"scenarios[{i}].{k} must be {kind.__name__} ({SCENARIO_KEYS[k][1]}) (got {v!r})")
        if item.get("weight", 1.0) <= 0 or not math.isfinite(item.get("weight", 1.0)):
            raise ValueError(f"scenarios[{i}].weight must be in (0, inf) (got {item['weight']!r})")
        if item.get("mass_scale", 1.0) <= 0:
            raise ValueError(f"scenarios[{i}].mass_scale must be in (0, inf) (got {item['mass_scale']!r})")
        try:
            scenario_config(cfg, item).validate()
        except ValueError as exc:
            raise ValueError(f"scenarios[{i}] ({item['name']}): {exc}") from None
        out.append(item)
    return out


def scenario_config(cfg, item: dict):
    """The TuneConfig of one scenario: the configured loop with the scenario's changes."""
    change = {k: v for k, v in item.items() if k not in ("name", "weight", "payload", "mass_scale")}
    scale = float(item.get("mass_scale", 1.0))
    change.update(payload=cfg.payload + float(item.get("payload", 0.0)), mass_scale=cfg.mass_scale * scale,
                  scenario_set="nominal", scenarios=[])
    for k in ("fv", "u_max", "amplitude"):
        if k in change:
            change[k] = [float(x) for x in change[k]]
    for k in ("quantum", "noise_std", "rate_noise_std", "control_period"):
        if k in change:
            change[k] = float(change[k])
    return dataclasses.replace(cfg, **change)


class Scenarios(NamedTuple):
    """A built scenario set: names, normalised weights, and groups of stacked simulations."""

    names: tuple
    weights: np.ndarray
    sims: tuple  # one Simulation per scenario (for analysis and traces)
    groups: tuple  # ((indices, stacked Simulation), ...)
    aggregate: str
    alpha: float

    @property
    def size(self) -> int:
        return len(self.names)


def build(cfg, saturation: str, items: Optional[list] = None) -> Scenarios:
    """The scenario set of ``cfg`` (``items`` overrides ``cfg.scenarios``/``cfg.scenario_set``)."""
    if items is None:
        items = scenario_items(cfg)
    cfgs = [scenario_config(cfg, it) for it in items]
    # one structure for as many as possible: the longest delay line, noise and quantum 0 rather than absent
    line = max(c.delay for c in cfgs)
    noisy = {k for k in ("noise_std", "rate_noise_std") if any(getattr(c, k) > 0 for c in cfgs)}
    quantised = any(c.quantum > 0 for c in cfgs)  # then quantum 0 (exact) for the others: one program
    sims = []
    for c in cfgs:
        sim = build_simulation(c, saturation)
        sensor = sim.sensor
        fill = {k: 0.0 for k in noisy
                if getattr(sensor, k) is None and not (k == "rate_noise_std" and sensor.velocity == "difference")}
        if quantised and sensor.quantum is None:
            fill["quantum"] = 0.0
        sensor = dataclasses.replace(sensor, max_delay=line, **fill)
        sims.append(dataclasses.replace(sim, sensor=sensor))
    groups = {}
    for i, sim in enumerate(sims):
        groups.setdefault(jax.tree.structure(sim), []).append(i)
    stacked = tuple((tuple(idx), jax.tree.map(lambda *x: jnp.stack([jnp.asarray(a) for a in x]),
                                              *[sims[i] for i in idx])) for idx in groups.values())
    w = np.asarray([float(it.get("weight", 1.0)) for it in items])
    return Scenarios(tuple(it["name"] for it in items), w / w.sum(), tuple(sims), stacked, cfg.aggregate,
                     float(cfg.cvar_alpha))


# Any other arm: the same set with a payload added instead of taken away (a model's payload
# is zero, and a bundled arm is rated for several kilograms: 2.5 for the PUMA 560, 3 for the Panda).
ARM_SET = (DEFAULT_SET[0], {"name": "payload +1 kg", "payload": 1.0}) + DEFAULT_SET[2:]


def scenario_items(cfg) -> list:
    if cfg.scenarios:
        return [dict(x) for x in cfg.scenarios]
    if cfg.scenario_set == "default":
        items = [dict(x) for x in (DEFAULT_SET if cfg.arm == arms.BOOK else ARM_SET)]
        if cfg.velocity == "difference":  # a differenced rate has no noise of its own: it inherits the position's
            for it in items:
                it.pop("rate_noise_std", None)
        return items
    return [{"name": "nominal"}]


def evaluate(scen: Scenarios, gains, evaluate_fn):
    """``evaluate_fn(sim, gains)`` of every scenario, stacked along a leading scenario axis in set order
    (with ``jaxarm.evaluate``: a Summary whose leaves have that axis)."""
    parts = [jax.vmap(lambda sim: evaluate_fn(sim, gains))(stacked) for _, stacked in scen.groups]
    order = np.argsort(np.concatenate([np.asarray(idx) for idx, _ in scen.groups]))
    joined = jax.tree.map(lambda *x: jnp.concatenate(x), *parts)
    return jax.tree.map(lambda a: a[order], joined)


def aggregate(c, scen: Scenarios):
    """The set's cost from per-scenario costs ``c`` (S,)."""
    w = jnp.asarray(scen.weights, c.dtype)
    if scen.aggregate == "mean":
        return jnp.sum(w * c)
    if scen.aggregate == "worst":
        return jnp.max(c)
    k = max(1, math.ceil((1 - scen.alpha) * scen.size - 1e-9))  # CVaR_alpha: the worst k
    worst = jnp.sort(c)[::-1][:k]
    return jnp.mean(worst)
