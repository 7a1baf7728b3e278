"""Deployable by default: the default goals (a coupled disk margin of 0.5 and 30 % set-point overshoot in every
scenario's loop) hold on the 6- and 7-joint arms, the tuned gains survive gain changes and an extra sample of
delay in the nonlinear rollout, and a run with the goals off says so and warns of fragile gains."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from jaxarm import analysis
from tuning.config import TuneConfig
from tuning.optimize import format_report
from tuning.problem import build_problem
from tuning.tuner import tune


def quiet(_):
    pass


def _gains(r, which="tuned"):
    return ja.Gains(*(np.asarray(r[which]["gains"][k], float) for k in ("kp", "kv", "ki")))


def _scaled(g: ja.Gains, n: int):
    """The gain sets of the robustness check: each joint's gains x0.6 and x1.6 alone, then all joints' at once."""
    sets = []
    for f in (0.6, 1.6):
        for j in range(n):
            s = np.ones(n)
            s[j] = f
            sets.append(s)
        sets.append(np.full(n, f))
    scale = np.stack(sets)  # (2n + 2, n)
    return ja.Gains(*(jnp.asarray(np.broadcast_to(np.asarray(k, float), (n,)) * scale)
                      for k in (g.kp, g.kv, g.ki))), scale


def check_deployable(cfg: TuneConfig, r: dict):
    """The default goals in every scenario's loop (the report's host figures: 32 configurations, the closed
    loop's own frequencies), and the nonlinear rollouts of the robustness check stable and free of chatter."""
    c = r["constraints"]
    assert c["min_disk_margin"] == 0.5 and c["max_overshoot"] == 0.3 and c["goals_off"] == [] and c["met"]
    assert r["warnings"] == []
    problem = build_problem(cfg)
    gains = _gains(r)
    n = cfg.n_joints
    seen = []
    for sim in problem.final_set.sims:  # each scenario's plant at the configured delay: the goals' loops
        sim = dataclasses.replace(sim, sensor=dataclasses.replace(sim.sensor, delay=cfg.delay))
        m = analysis.loop_margins(sim, gains)
        steps = analysis.loop_responses(sim, gains)
        seen.append((float(m["disk_margin"]), float(np.max(steps["overshoot"]))))
        assert m["disk_margin"] >= 0.5 * (1 - 5e-3), seen
        assert np.max(steps["overshoot"]) <= 0.3 * 1.02, seen
    # the nonlinear rollout, hard limits: every joint's gains x0.6 and x1.6, alone and all at once, and one
    # more sample of delay
    final = problem.final
    batch, scale = _scaled(gains, n)
    s = jax.jit(jax.vmap(lambda g: ja.evaluate(final, g)))(batch)
    late = dataclasses.replace(final, sensor=dataclasses.replace(final.sensor, delay=final.sensor.delay + 1))
    d = ja.evaluate(late, gains)
    diverged = np.append(np.asarray(s.diverged), bool(d.diverged))
    chatter = np.append(np.max(np.asarray(s.chatter), axis=-1), np.max(np.asarray(d.chatter)))
    assert not np.any(diverged), scale[np.asarray(s.diverged)]
    assert np.all(chatter <= cfg.max_chatter), chatter
    return seen


@pytest.mark.slow
def test_the_pandas_default_gains_are_deployable(tmp_path):
    """(The PUMA 560's: tests/test_arms_tuning.py, on the run of its command line.)"""
    # the configured gains overshoot 31-33 % in the payload scenario: the steps and the polish bring every
    # scenario's loop within the goals (two steps alone did not)
    cfg = TuneConfig(arm="panda", duration=0.3, iterations=10, explore=8, starts=2, out=str(tmp_path))
    r = tune(cfg, log=quiet)
    check_deployable(cfg.validate(), r)


def test_a_run_with_the_goals_off_says_so_and_warns_of_fragile_gains(tmp_path):
    """Lightly damped starting gains (joint 1's phase margin 8 deg, coupled disk margin 0.13, 79 % overshoot),
    the goals off, one step: result.json and the text report name the goals that are off and say in words
    what destabilises the tuned loop."""
    cfg = TuneConfig(out=str(tmp_path), duration=0.3, iterations=1, starts=1, explore=0, scenario_set="nominal",
                     kp=[400.0, 900.0], kv=[12.0, 3.0], ki=[400.0, 200.0], per_joint=True,
                     min_disk_margin=0.0, max_overshoot=float("inf"))
    r = tune(cfg, log=quiet)
    assert r["constraints"]["goals_off"] == ["min_disk_margin", "max_overshoot"]
    assert r["constraints"]["min_disk_margin"] is None and r["constraints"]["max_overshoot"] is None
    m = r["tuned"]["margins"]
    assert m["disk_margin"] < 0.3 and any(w.startswith("fragile loop: coupled disk margin") for w in r["warnings"])
    text = format_report(r)
    assert "deployability goals off in this run: min_disk_margin, max_overshoot" in text
    assert "WARNING: fragile loop" in text and "destabilises it" in text
    assert "margins per joint (its loop with the others closed, worst over the motion)" in text
