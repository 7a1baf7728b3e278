"""Scenario sets and deployability constraints: the robust objective the tuner uses by default."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxarm as ja
from jaxarm import analysis
from tuning import costs
from tuning.config import TuneConfig
from tuning.params import to_params
from tuning.problem import build_problem, constraint_radii, objective, penalty
from tuning.tuner import Interrupted, tune

SHORT = dict(duration=0.3, iterations=6, starts=2, eval_every=2, checkpoint_every=2)


def quiet(_):
    pass


@pytest.mark.parametrize("aggregate, alpha", [("mean", 0.5), ("worst", 0.5), ("cvar", 0.5), ("cvar", 0.0)])
def test_set_objective_equals_a_python_loop_over_the_scenarios(aggregate, alpha):
    cfg = TuneConfig(duration=0.3, aggregate=aggregate, cvar_alpha=alpha,
                     scenarios=[{"name": "a"}, {"name": "light", "payload": -0.3, "weight": 2.0},
                                {"name": "noisy", "noise_std": 1e-4, "noise_seed": 3},
                                {"name": "late", "delay": 2}, {"name": "slow", "control_period": 2e-3}])
    prob = build_problem(cfg)
    assert len(prob.final_set.groups) < prob.final_set.size  # stacked: fewer programs than scenarios
    theta = jnp.asarray(prob.theta0) + 0.05
    gains = to_params(theta, prob.space)
    got = objective(prob.final_set, prob.space, prob.spec)(theta)
    loop = np.array([float(costs.cost(ja.evaluate(sim, gains), prob.spec, cfg.duration)) for sim in prob.final_set.sims])
    w = np.array([1, 2, 1, 1, 1]) / 6
    want = {"mean": np.sum(w * loop), "worst": np.max(loop),
            "cvar": np.mean(np.sort(loop)[::-1][:int(np.ceil((1 - alpha) * 5))])}[aggregate]
    np.testing.assert_allclose(float(got), want, rtol=2e-5)
    # every scenario's simulation is the configured one with its changes
    light = prob.final_set.sims[1]
    assert light.plant.m2 == pytest.approx(0.7) and prob.final_set.sims[4].period == 2e-3
    assert int(prob.final_set.sims[3].sensor.delay) == 2


def test_constraint_radii_agree_with_the_exact_margins_on_random_gains(rng):
    prob = build_problem(TuneConfig(duration=0.5, max_noise_step=0.0, min_disk_margin=0.0,
                                    max_overshoot=math.inf))  # the margins alone: no noise or deployability goal
    c = prob.constraints
    base = ja.book_simulation(ja.classical_pid, duration=0.5)
    conservative = 0
    for _ in range(16):
        g = ja.Gains(kp=float(np.exp(rng.uniform(np.log(200), np.log(2e4)))),
                     kv=float(np.exp(rng.uniform(np.log(10), np.log(600)))),
                     ki=float(np.exp(rng.uniform(np.log(10), np.log(2e4)))))
        r = np.asarray(constraint_radii(c, g))
        holds = bool(np.all(r < 1 - c.delta))
        m = analysis.loop_margins(base, g)
        exact = float(m["gain_margin"]) >= 2 and int(m["delay_margin"]) >= 1
        light = analysis.loop_margins(prob.final_set.sims[1], g)
        exact = exact and float(light["gain_margin"]) >= 2 and int(light["delay_margin"]) >= 1
        assert exact or not holds  # the radii never pass gains the exact margins fail
        conservative += exact and not holds  # a pole within 2e-6 of the unit circle counts as unstable
        assert (float(penalty(c._replace(cushion=0.0), g)) == 0.0) == holds
        assert float(penalty(c, g)) > 0.0 or holds  # the cushion only ever adds penalty inside the region
    assert conservative <= 1


def test_an_infeasible_scenario_is_reported_with_its_numbers(tmp_path):
    lines = []
    cfg = TuneConfig(out=str(tmp_path), duration=0.3, iterations=1, starts=2, eval_every=1,
                     scenarios=[{"name": "nominal"}, {"name": "heavy", "payload": 1.0}])
    r = tune(cfg, log=lines.append)
    assert any(s.startswith("infeasible (heavy)") for s in lines)
    assert not r["scenario_feasibility"]["heavy"]["feasible"] and r["scenario_feasibility"]["nominal"]["feasible"]
    assert r["scenario_feasibility"]["heavy"]["required"][0] > 35.0


def test_short_default_run_meets_the_margins_and_does_not_chatter(tmp_path):
    r = tune(TuneConfig(out=str(tmp_path), **SHORT), log=quiet)
    assert r["constraints"]["met"] and r["constraints"]["margins_enforced"]
    for s in r["tuned"]["scenarios"]:
        assert max(s["chatter"]) <= 0.01 and not s["diverged"]
        if s["name"] != "1-sample delay":  # its margins include its own delay
            assert s["gain_margin"] >= 2 and s["delay_margin"] >= 1
        else:
            assert s["delay_margin"] >= 0
    assert not r["tuned"]["checks"]["no_limit"]["diverged"]
    assert r["tuned"]["cost"] <= r["initial"]["cost"]


@pytest.mark.slow
def test_resume_reproduces_an_uninterrupted_robust_run(tmp_path):
    whole = tune(TuneConfig(out=str(tmp_path / "whole"), **SHORT), log=quiet)
    cfg = TuneConfig(out=str(tmp_path / "split"), **SHORT)
    with pytest.raises(Interrupted):
        tune(cfg, log=quiet, stop_after=2)
    resumed = tune(cfg, log=quiet)
    assert resumed["tuned"]["gains"] == whole["tuned"]["gains"]
    assert resumed["history"]["eval_feasible"] == whole["history"]["eval_feasible"]


@pytest.mark.parametrize(
    "scenario, needle",
    [
        ({"payload": "heavy"}, "payload"),
        ({"warp": 1}, "unknown key"),
        ({"weight": 0.0}, "weight"),
        ({"delay": -1}, "delay"),
        ({"control_period": 1.5e-3}, "dt must divide"),
        ("nominal", "table"),
    ],
)
def test_bad_scenarios_name_the_scenario_and_key(scenario, needle):
    with pytest.raises(ValueError, match=needle):
        TuneConfig(scenarios=[scenario]).validate()


def test_scenarios_round_trip_through_toml():
    import tomllib

    from tuning.config import to_toml

    cfg = TuneConfig(scenarios=[{"name": "light arm", "payload": -0.2}, {"name": "late", "delay": 1}])
    back = TuneConfig.from_dict(tomllib.loads(to_toml(cfg)))
    assert back.scenarios == cfg.scenarios and back == TuneConfig(**{**cfg.to_dict(), "out": back.out})
