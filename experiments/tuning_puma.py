"""The tuner against CMA-ES and random search on the PUMA 560 (18 gains) or the Panda (21) at equal evaluations.

Per-joint PID for the PUMA 560 with torque limits (50, 100, 50, 10, 10, 10) N m, a
0.5 s horizon and the arm's default robust scenario set without the noise goal, every method on the
problem's whole objective on the hard-limit model (as experiments.tuning_baselines): the tuner
with its defaults (at 18 parameters ``polish_share`` 'auto' is 0.5: ten Levenberg-Marquardt steps,
then a local CMA-ES with the other ten steps' evaluations), seeds 0, 1, 2; then, seed for seed with
the tuner's number of evaluations, the external CMA-ES (pycma: sigma0 0.7 log-gain units, its
default population, the box theta0 +- 3 widened to hold the tuner's results, as
experiments.tuning_baselines --cma pycma), the project's own CMA-ES (population 16) and random
search.  ``--arm panda``: the Panda's per-joint PID at its effort limits, same horizon and set.
``--polish-share 0`` runs the tuner's steps alone, as before the hand-off.  About 25
minutes on 2 cores, most of it compiling the 6-joint programs and running the baselines; not part
of run_all.
"""

from __future__ import annotations

import math
import tempfile

import numpy as np

from experiments._common import parser, report, save_json
from experiments.tuning_baselines import _median, _theta, add_polish_share, pycma_es
from tuning import baselines
from tuning.config import TuneConfig
from tuning.problem import build_problem
from tuning.tuner import tune

# without the noise goal the default has had since (max_noise_step auto), as the table in the docs was measured
PROBLEM = dict(arm="puma560", u_max=[50.0, 100.0, 50.0, 10.0, 10.0, 10.0], duration=0.5, train_saturation="hard",
               max_noise_step=0.0)
# --arm panda: the Panda's per-joint PID (21 gains) at its own effort limits (87 N m, 12 N m at the wrist)
PROBLEMS = {"puma560": PROBLEM, "panda": dict(arm="panda", duration=0.5, train_saturation="hard", max_noise_step=0.0)}
METHODS = (("tuner", "tuner"), ("pycma", "CMA-ES (pycma)"), ("cma_es", "CMA-ES (own, population 16)"),
           ("random", "random"))


def main(argv=None) -> int:
    p = parser("tuning_puma", __doc__)
    add_polish_share(p)
    p.add_argument("--arm", choices=tuple(PROBLEMS), default="puma560",
                   help="the arm (panda: write to another --out, e.g. experiments/output/tuning_panda)")
    args = p.parse_args(argv)
    over = dict(PROBLEMS[args.arm], polish_share=args.polish_share)
    if args.quick:
        over.update(duration=0.1, iterations=2, starts=2, explore=4)
    seeds = (0,) if args.quick else (0, 1, 2)
    res = {"problem": over, "tuner": [], "pycma": [], "cma_es": [], "random": []}
    with tempfile.TemporaryDirectory() as scratch:
        cfg0 = TuneConfig(**{**over, "out": scratch})
        problem = build_problem(cfg0)
        fn = baselines.problem_objective(problem)
        cost = lambda th: float(np.asarray(fn(np.asarray(th, np.float32)[None]))[0])  # noqa: E731
        for seed in seeds:
            r = tune(TuneConfig(**{**over, "seed": seed, "out": f"{scratch}/{seed}"}), fresh=True, log=lambda s: None)
            theta = _theta(r, problem)
            t = r["time_s"]
            res["tuner"].append({"seed": seed, "cost": cost(theta), "evaluations": int(r["evaluations"]),
                                 "feasible": bool(r["tuned"]["constraints_met"]), "theta": theta.tolist(),
                                 "polish_share": r["polish_share"],
                                 "seconds": t["optimisation"] + t["exploration"] + t["polish"]})
    reach = max(float(np.max(np.abs(np.asarray(x["theta"]) - problem.theta0))) for x in res["tuner"])
    span = max(3.0, math.ceil(2 * (reach + 0.5)) / 2)  # the baselines' box holds every tuner result
    res.update(parameters=problem.space.size, initial=cost(problem.theta0), box=span)
    for own in res["tuner"]:
        seed, evals = own["seed"], own["evaluations"]
        runs = {"pycma": pycma_es(problem, fn, budget=evals, span=span, seed=seed),
                "cma_es": baselines.cma_es(problem, budget=evals, seed=seed, span=span, objective=fn),
                "random": baselines.random_search(problem, budget=evals, batch=64, seed=seed, span=span, objective=fn)}
        for key, x in runs.items():
            res[key].append({"seed": seed, "cost": x.cost, "evaluations": int(x.rollouts[-1]),
                             "seconds": x.seconds[-1]})
    res["median"] = {key: _median([x["cost"] for x in res[key]]) for key, _ in METHODS}
    save_json(args.out, "results.json", res)
    lines = [f"{args.arm}, {res['parameters']} gains, the tuner's evaluations for every method (seed for seed); "
             f"initial cost {res['initial']:.4e}; box theta0 +- {span:g}; tuner polish_share {args.polish_share}", "",
             "| method | " + " | ".join(f"seed {s}" for s in seeds) + " | median | evaluations | s (median) |",
             "| --- |" + " ---: |" * (len(seeds) + 3)]
    for key, name in METHODS:
        xs = res[key]
        lines.append(f"| {name} | " + " | ".join(f"{x['cost']:.4e}" for x in xs) + f" | {res['median'][key]:.4e} | "
                     f"{', '.join(str(x['evaluations']) for x in xs)} | {_median([x['seconds'] for x in xs]):.1f} |")
    ratio = res["median"]["tuner"] / res["median"]["pycma"]
    lines += ["", f"tuner median / pycma median: {ratio:.3f}"]
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
