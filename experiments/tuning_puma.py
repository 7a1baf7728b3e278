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

The tuner's ``--gain-schedule``, ``--optimizer``, ``--grad-mode``, ``--lr``, ``--iterations``,
``--starts`` and ``--explore`` are passed on to it, so the same benchmark runs a gain schedule and
the method chosen for it: ``--gain-schedule 1 --optimizer adam --grad-mode reverse`` is the PUMA's
K = 1 schedule (198 parameters) under reverse-mode Adam.  ``--baselines`` picks the methods run
against it (``pycma_time``: pycma for the tuner's seconds instead of its evaluations), ``--seeds``
how many seeds, ``--reference N`` a long pycma run beside them.  The tuner counts a gradient as
1 + P evaluations in either mode; on the 2-core development machine a reverse-mode gradient of the
K = 1 schedule took about that long (the tuner's 6,040 counted evaluations took the time of 4,769
to 7,106 of pycma's).
"""

from __future__ import annotations

import math
import tempfile

import numpy as np

from experiments._common import parser, report, save_json
from experiments.tuning_baselines import _median, _theta, add_polish_share, add_tuner_option, pycma_es, reference
from tuning import baselines
from tuning.config import TuneConfig
from tuning.problem import build_problem
from tuning.tuner import tune

# without the noise goal the default has had since (max_noise_step auto), as the table in the docs was measured
# the problem the recorded tables were measured on: the noise goal and the deployability goals (disk margin,
# overshoot; default since) off, so the baselines and the tuner search the same objective as then
GOALS_OFF = dict(max_noise_step=0.0, min_disk_margin=0.0, max_overshoot=float("inf"))
PROBLEM = dict(arm="puma560", u_max=[50.0, 100.0, 50.0, 10.0, 10.0, 10.0], duration=0.5, train_saturation="hard",
               **GOALS_OFF)
# --arm panda: the Panda's per-joint PID (21 gains) at its own effort limits (87 N m, 12 N m at the wrist)
PROBLEMS = {"puma560": PROBLEM, "panda": dict(arm="panda", duration=0.5, train_saturation="hard", **GOALS_OFF)}
METHODS = (("tuner", "tuner"), ("pycma", "CMA-ES (pycma)"), ("pycma_time", "CMA-ES (pycma), equal time"),
           ("cma_es", "CMA-ES (own, population 16)"), ("random", "random"))
BASELINES = tuple(key for key, _ in METHODS[1:])
# the tuner's options this benchmark passes on (a gain schedule and the method that tunes it, for instance)
TUNER_FLAGS = ("--gain-schedule", "--optimizer", "--grad-mode", "--lr", "--iterations", "--starts", "--explore")
TUNER_OPTIONS = tuple(f[2:].replace("-", "_") for f in TUNER_FLAGS)


def main(argv=None) -> int:
    p = parser("tuning_puma", __doc__)
    add_polish_share(p)
    for flag in TUNER_FLAGS:
        add_tuner_option(p, flag)
    p.add_argument("--arm", choices=tuple(PROBLEMS), default="puma560",
                   help="the arm (panda: write to another --out, e.g. experiments/output/tuning_panda)")
    p.add_argument("--seeds", type=int, choices=(1, 2, 3), default=3, help="seeds 0 .. N-1")
    p.add_argument("--reference", type=int, default=0, metavar="N",
                   help="also run pycma for N evaluations (seed 0) from the initial gains: the lowest cost a long "
                        "search finds; 0 = none")
    p.add_argument("--baselines", nargs="+", choices=BASELINES, default=list(BASELINES),
                   help="the methods run against the tuner")
    args = p.parse_args(argv)
    if not 0 <= args.reference <= 10**6:
        p.error(f"--reference must be in [0, 1000000] (got {args.reference})")
    over = dict(PROBLEMS[args.arm], polish_share=args.polish_share)
    over.update({k: getattr(args, k) for k in TUNER_OPTIONS if hasattr(args, k)})
    if args.quick:
        over.update(duration=0.1, iterations=2, starts=2, explore=4)
    seeds = (0,) if args.quick else tuple(range(args.seeds))
    methods = [(key, name) for key, name in METHODS if key == "tuner" or key in args.baselines]
    res = {"problem": over, **{key: [] for key, _ in methods}}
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
                                 "polish_share": r["polish_share"], "grad_mode": r["grad_mode"],
                                 "seconds": t["optimisation"] + t["exploration"] + t["polish"]})
    reach = max(float(np.max(np.abs(np.asarray(x["theta"]) - problem.theta0))) for x in res["tuner"])
    span = max(3.0, math.ceil(2 * (reach + 0.5)) / 2)  # the baselines' box holds every tuner result
    res.update(parameters=problem.space.size, initial=cost(problem.theta0), box=span)
    for own in res["tuner"]:
        seed, evals, seconds = own["seed"], own["evaluations"], own["seconds"]
        run = {"pycma": lambda: pycma_es(problem, fn, budget=evals, span=span, seed=seed),
               "pycma_time": lambda: pycma_es(problem, fn, seconds=seconds, span=span, seed=seed),
               "cma_es": lambda: baselines.cma_es(problem, budget=evals, seed=seed, span=span, objective=fn),
               "random": lambda: baselines.random_search(problem, budget=evals, batch=64, seed=seed, span=span,
                                                         objective=fn)}
        for key, _ in methods[1:]:
            x = run[key]()
            res[key].append({"seed": seed, "cost": x.cost, "evaluations": int(x.rollouts[-1]),
                             "seconds": x.seconds[-1]})
    res["median"] = {key: _median([x["cost"] for x in res[key]]) for key, _ in methods}
    if args.reference:
        res["reference"] = reference(problem, fn, args.reference, span, (0,),
                                     [x["cost"] for key, _ in methods for x in res[key]])
    save_json(args.out, "results.json", res)
    tuned = {k: v for k, v in over.items() if k in TUNER_OPTIONS}
    lines = [f"{args.arm}, {res['parameters']} parameters, the tuner's evaluations for every method (seed for seed; "
             f"'equal time': the tuner's seconds); initial cost {res['initial']:.4e}; box theta0 +- {span:g}; tuner "
             f"polish_share {args.polish_share}" + "".join(f", {k} {v}" for k, v in tuned.items())
             + f"; gradient mode {res['tuner'][0]['grad_mode']}", "",
             "| method | " + " | ".join(f"seed {s}" for s in seeds) + " | median | evaluations | s (median) |",
             "| --- |" + " ---: |" * (len(seeds) + 3)]
    for key, name in methods:
        xs = res[key]
        lines.append(f"| {name} | " + " | ".join(f"{x['cost']:.4e}" for x in xs) + f" | {res['median'][key]:.4e} | "
                     f"{', '.join(str(x['evaluations']) for x in xs)} | {_median([x['seconds'] for x in xs]):.1f} |")
    lines.append("")
    for key, name in methods[1:]:
        lines.append(f"tuner median / {name} median: {res['median']['tuner'] / res['median'][key]:.3f}")
    if args.reference:
        ref = res["reference"]
        lines += ["", f"reference: pycma for {ref['budget']} evaluations (seed 0) reaches {ref['best']:.4e} in "
                  f"{ref['seconds'][0]:.0f} s; the lowest cost of any run here {ref['best_any']:.4e}"]
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
