"""The tuner against CMA-ES and random search on the PUMA 560 (18 gains) at equal evaluations.

Per-joint PID for the PUMA 560 with torque limits (50, 100, 50, 10, 10, 10) N m, a
0.5 s horizon and the arm's default robust scenario set without the noise goal, every method on the
problem's whole objective on the hard-limit model (as experiments.tuning_baselines):
the tuner with its defaults (seed 0), then CMA-ES and random search, seeds 0, 1, 2,
each with the tuner's number of evaluations.  About 10 minutes on 2 cores, most of it
compiling the 6-joint programs; not part of run_all.
"""

from __future__ import annotations

import tempfile

import numpy as np

from experiments._common import parser, report, save_json
from experiments.tuning_baselines import _theta
from tuning import baselines
from tuning.config import TuneConfig
from tuning.problem import build_problem
from tuning.tuner import tune

# without the noise goal the default has had since (max_noise_step auto), as the table in the docs was measured
PROBLEM = dict(arm="puma560", u_max=[50.0, 100.0, 50.0, 10.0, 10.0, 10.0], duration=0.5, train_saturation="hard",
               max_noise_step=0.0)


def main(argv=None) -> int:
    args = parser("tuning_puma", __doc__).parse_args(argv)
    over = dict(PROBLEM, **(dict(duration=0.1, iterations=2, starts=2, explore=4) if args.quick else {}))
    seeds = (0,) if args.quick else (0, 1, 2)
    with tempfile.TemporaryDirectory() as scratch:
        cfg = TuneConfig(**{**over, "out": scratch})
        problem = build_problem(cfg)
        fn = baselines.problem_objective(problem)
        cost = lambda th: float(np.asarray(fn(np.asarray(th, np.float32)[None]))[0])  # noqa: E731
        r = tune(cfg, fresh=True, log=lambda s: None)
    theta = _theta(r, problem)
    evals = int(r["evaluations"])
    res = {"problem": over, "parameters": problem.space.size, "initial": cost(problem.theta0),
           "tuner": {"cost": cost(theta), "evaluations": evals,
                     "seconds": r["time_s"]["optimisation"] + r["time_s"]["exploration"] + r["time_s"]["polish"]},
           "cma_es": [], "random": []}
    for seed in seeds:
        c = baselines.cma_es(problem, budget=evals, seed=seed, span=3.0, objective=fn)
        q = baselines.random_search(problem, budget=evals, batch=64, seed=seed, span=3.0, objective=fn)
        res["cma_es"].append({"seed": seed, "cost": c.cost, "seconds": c.seconds[-1]})
        res["random"].append({"seed": seed, "cost": q.cost, "seconds": q.seconds[-1]})
    save_json(args.out, "results.json", res)
    lines = [f"PUMA 560, {res['parameters']} gains, {evals} evaluations each; initial cost {res['initial']:.4e}", "",
             "| method | seed | cost | s |", "| --- | ---: | ---: | ---: |",
             f"| tuner | 0 | {res['tuner']['cost']:.4e} | {res['tuner']['seconds']:.1f} |"]
    lines += [f"| {name} | {x['seed']} | {x['cost']:.4e} | {x['seconds']:.1f} |"
              for name, key in (("CMA-ES", "cma_es"), ("random", "random")) for x in res[key]]
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
