"""The tuner against CMA-ES, random search and grid search at equal budgets.

Every method minimises the same function of the same log-gain vector: the
problem's whole objective on the hard-limit model (its scenario set's
aggregate cost plus the margin penalty; for the one-loop problems, the cost
plus the penalty that keeps the sampled loop stable), inside the box theta0 +-
3 (a factor of 20 either way, or wider: below) for the baselines.  The tuner (exploration,
then Levenberg-Marquardt; with ``--polish N``, Levenberg-Marquardt until it stalls and
then a local CMA-ES of N evaluations from its best point; with ``--restart-sigma S``, restarts of
stalled starts near the best one; ``train_saturation = "hard"``,
so it sees this very function, or with ``--train-saturation surrogate`` the same values
with the smooth clip's derivative) runs with seeds 0, 1, 2 (``--seeds N``: 0 .. N-1); each baseline gets, seed for seed, the
tuner's number of evaluations (a forward-mode value and Jacobian counts 1 + P,
every exploration point, trial step and polishing sample 1; one evaluation of a scenario-set
problem is one rollout per scenario, for every method alike) and, separately,
the tuner's wall time (exploration, steps and polish; compilation excluded for every
method).  The baselines' box is widened (in steps of 0.5) where a tuner
result lies outside theta0 +- 3, so that they can reach it too.  The table
gives medians over the seeds.  The optax Adam tuner (the previous
default: no exploration, 60 steps) is shown for one seed as a reference.

With ``--cma pycma`` the CMA-ES is the external one (pycma, ``pip install -e ".[bench]"``): sigma0 0.7
log-gain units, the library's default population 4 + floor(3 ln P), its own bound handling in the box,
seeded with the run's seed; the default ``internal`` is the project's own (tuning/cma.py, population 16).
``varying_inertia_*`` are the gain-schedule problem of docs/tuning.md (an arm whose joint-1 inertia varies
17-fold over the motion), per joint and with a K = 1 schedule.  ``--reference N`` also runs pycma for N
evaluations a seed from the initial gains: the lowest cost a long search finds, against which a target
such as "2x lower than CMA-ES at equal evaluations" can be judged reachable or not.
"""

from __future__ import annotations

import argparse
import math
import tempfile

import numpy as np

import jaxarm as ja

from experiments._common import parser, plt, report, save_figure, save_json
from jaxarm.schedule import WEIGHTS
from tuning import baselines
from tuning.config import PLAIN, TuneConfig
from tuning.optimize import _parse
from tuning.options import BY_NAME, check_value
from tuning.params import from_params
from tuning.plots import best_so_far
from tuning.problem import build_problem
from tuning.tuner import tune

SEEDS = (0, 1, 2)
HARD = dict(train_saturation="hard")
PROBLEMS = {
    # the one-loop problems (stable sampled loop required, no margins)
    "book_pid_35Nm": dict(PLAIN, per_joint=False),
    "book_pid_per_joint_35Nm": dict(PLAIN, per_joint=True),
    "pd_gravity_per_joint_35Nm": dict(PLAIN, law="pd_gravity", per_joint=True, kp=[100.0], kv=[20.0]),
    "ex342_disturbance_pid_ct": dict(PLAIN, per_joint=False, law="pid_computed_torque", tau_d=[1.0],
                                     kp=[100.0], kv=[20.0], ki=[500.0], u_max=[math.inf]),
    # held out from the design of the tuner: another arm, a point-to-point move
    "other_arm_pid_per_joint": dict(PLAIN, per_joint=True, m1=1.5, m2=0.5, a1=0.7, a2=0.5, fv=[0.5, 0.2],
                                    u_max=[25.0, 8.0], kp=[400.0], kv=[40.0], ki=[400.0]),
    "quintic_move_pid_per_joint": dict(PLAIN, per_joint=True, trajectory="quintic", target=[0.6, -0.6],
                                       move_time=1.5, duration=2.5, x0=[]),
    # the robust default: four scenarios, gain margin 2, delay margin 1, torque-variation term; without the
    # noise goal and the deployability goals the default has had since (max_noise_step, min_disk_margin and
    # max_overshoot auto), as the table in the README was measured
    "robust_default_per_joint": dict(per_joint=True, max_noise_step=0.0, min_disk_margin=0.0,
                                     max_overshoot=math.inf),
    "robust_default_shared": dict(per_joint=False, max_noise_step=0.0, min_disk_margin=0.0, max_overshoot=math.inf),
}
# the gain-schedule problem (tests/test_schedule.py, docs/tuning.md): PD-gravity at a 4 ms loop on an arm whose
# joint-1 inertia is 9 + 8 cos q2, the elbow swept over 0..2.8 rad
VARYING = dict(m2=4.0, trajectory="sinusoid", amplitude=[0.5, 1.4], offset=[0.0, 1.4], period=4.0, duration=4.0,
               x0=[], control_period=0.004, u_max=[400.0, 150.0], kp=[2500.0], kv=[100.0], law="pd_gravity",
               scenario_set="nominal", float64=True,
               min_disk_margin=0.0, max_overshoot=math.inf)  # as measured: before the deployability goals
EXTRA = {
    "varying_inertia_per_joint": dict(VARYING),
    "varying_inertia_schedule": dict(VARYING, gain_schedule=1),
}


def _theta(result, problem):
    """The tuned gains of a result as the log-gain vector the baselines search."""
    g = result["tuned"]["gains"]
    gains = ja.Gains(*(np.asarray(g[k], float) for k in ("kp", "kv", "ki")))
    lp = result["tuned"].get("law_params", {})
    if WEIGHTS[0] in lp:  # a gain schedule: its weights too (a PD law's result lists no ki weights: zeros)
        zero = np.zeros_like(np.asarray(lp[WEIGHTS[0]], float))
        gains = ja.Schedule(gains, *(np.asarray(lp[k], float) if k in lp else zero for k in WEIGHTS))
    return from_params(gains, problem.space)


def add_tuner_option(p, flag: str, default=None) -> None:
    """The tuner's option ``flag`` ("--polish-share": spelled out, so that the docs' commands can be checked
    against this source) as it declares it (its words and range, its errors), for the experiments that pass it
    on to the tuner; ``default`` None leaves the option at the tuner's own default (no attribute unless given)."""
    name = flag[2:].replace("-", "_")
    o = BY_NAME[name]
    if o.kind == "str":
        kw = dict(choices=sorted(o.allowed()))
    else:
        words = _parse(o)

        def parse(text):
            v = words(text)
            try:
                check_value(o, v)
            except ValueError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
            return v

        kw = dict(type=parse)
    text = f"the tuner's {o.flag}: {o.help}" + ("" if default is not None else " (default: the tuner's)")
    p.add_argument(o.flag, dest=name, default=argparse.SUPPRESS if default is None else default,
                   help=text.replace("%", "%%"), **kw)


def add_polish_share(p) -> None:
    add_tuner_option(p, "--polish-share", BY_NAME["polish_share"].default)


def _median(xs):
    return float(np.median(np.asarray(xs, float)))


def pycma_es(problem, objective, budget=None, seconds=None, sigma0: float = 0.7, span: float = 3.0, seed: int = 0):
    """The external CMA-ES (pycma) on the same objective, box and bookkeeping as tuning.baselines' methods."""
    import cma

    if (budget is None) == (seconds is None):
        raise ValueError("give exactly one of budget or seconds")
    lo, hi = baselines._box(problem, span)
    es = cma.CMAEvolutionStrategy(np.asarray(problem.theta0, float), sigma0,
                                  {"bounds": [lo.tolist(), hi.tolist()], "seed": seed + 1, "verbose": -9,
                                   "tolfun": 0, "tolx": 0, "tolfunhist": 0, "tolstagnation": 10**9})

    def tell(x, c):  # float64 lists: 1e300 fits where a cost is not finite
        es.tell(list(x), np.where(np.isfinite(c), np.asarray(c, float), 1e300).tolist())

    return baselines.ask_tell(baselines._Evaluator(problem, objective), es.ask, tell, budget, seconds)


def reference(problem, objective, budget: int, span: float, seeds, others=()) -> dict:
    """The lowest objective a long search finds: pycma with ``budget`` evaluations from theta0, one run per seed,
    in the benchmark's box; ``best_any`` is the lowest of those and of the benchmark's own costs ``others``.
    Where half a baseline's cost lies below it, no method is known to reach 2x lower (a basin none of these runs
    found could still hold one)."""
    runs = [pycma_es(problem, objective, budget=budget, span=span, seed=seed) for seed in seeds]
    best = min(x.cost for x in runs)
    return {"budget": budget, "seeds": list(seeds), "costs": [x.cost for x in runs],
            "seconds": [x.seconds[-1] for x in runs], "best": best, "best_any": min([best, *others]),
            "theta": np.asarray(min(runs, key=lambda x: x.cost).theta).tolist()}


def run_problem(name: str, overrides: dict, quick: bool, scratch: str, log, polish: int = 0,
                train_saturation: str = "hard", seeds=SEEDS, restart_sigma: float = 0.0, cma: str = "internal",
                polish_share="auto", reference_budget: int = 0):
    seeds = tuple(seeds)[:1] if quick else tuple(seeds)
    base = dict(HARD, polish=polish, train_saturation=train_saturation, restart_sigma=restart_sigma,
                polish_share=polish_share)
    if quick:
        base.update(duration=1.0, iterations=3, starts=2, explore=8)
    cfg0 = TuneConfig(**{**base, **overrides, "out": f"{scratch}/{name}"})
    problem = build_problem(cfg0)
    fn = baselines.problem_objective(problem)
    P = problem.space.size
    evaluate = lambda theta: float(np.asarray(fn(np.asarray(theta, np.float32)[None]))[0])  # noqa: E731
    runs = {m: [] for m in ("lm", "cma-es@evals", "cma-es@time", "random@evals")}
    tuned = []
    for seed in seeds:
        cfg = TuneConfig(**{**cfg0.to_dict(), "seed": seed, "out": f"{scratch}/{name}_{seed}"})
        log(f"[{name}] tuner, seed {seed}")
        r = tune(cfg, fresh=True, log=lambda s: None)
        r.pop("_traces")
        theta = _theta(r, problem)
        tuned.append(r)
        runs["lm"].append(dict(cost=evaluate(theta), evals=int(r["evaluations"]),
                               seconds=float(r["time_s"]["optimisation"] + r["time_s"]["exploration"] + r["time_s"]["polish"]),
                               feasible=bool(r["tuned"]["constraints_met"]), gains=r["tuned"]["gains"],
                               theta=theta.tolist()))
    # the baselines' box holds every tuner result (the tuner itself is not boxed)
    reach = max(float(np.max(np.abs(np.asarray(x["theta"]) - problem.theta0))) for x in runs["lm"])
    span = max(3.0, math.ceil(2 * (reach + 0.5)) / 2)
    curves = {}
    for seed, r, own in zip(seeds, tuned, runs["lm"]):
        evals, seconds = own["evals"], own["seconds"]
        log(f"[{name}] baselines, seed {seed}: {evals} evaluations, {seconds:.1f} s, box theta0 +- {span:g}")
        if cma == "pycma":
            es = lambda **kw: pycma_es(problem, fn, seed=seed, span=span, **kw)  # noqa: E731
        else:
            es = lambda **kw: baselines.cma_es(problem, seed=seed, span=span, objective=fn, **kw)  # noqa: E731
        cma_run = es(budget=evals)
        runs["cma-es@evals"].append(dict(cost=cma_run.cost, evals=cma_run.rollouts[-1],
                                         seconds=cma_run.seconds[-1]))
        timed = es(seconds=seconds)
        runs["cma-es@time"].append(dict(cost=timed.cost, evals=timed.rollouts[-1], seconds=timed.seconds[-1]))
        rnd = baselines.random_search(problem, budget=evals, batch=64, seed=seed, span=span, objective=fn)
        runs["random@evals"].append(dict(cost=rnd.cost, evals=rnd.rollouts[-1], seconds=rnd.seconds[-1]))
        if seed == seeds[0]:
            h = r["history"]
            best = best_so_far(h)[0]  # as the tuner ranks its results, the restored points included
            x = [h["rollouts"][0]] + [h["rollouts"][i - 1] for i in h["eval_iteration"][1:]]
            if h.get("polish") and h["polish"]["evaluations"]:  # then the polishing generations
                x += h["polish"]["evaluations"]
                best = np.minimum.accumulate(np.concatenate([best, h["polish"]["best_cost"]]))
            curves = {"tuner (judged on the hard model)": (x, best.tolist()),
                      "cma-es": (cma_run.rollouts, cma_run.best_cost), "random": (rnd.rollouts, rnd.best_cost)}
    per_axis = max(2, int(math.floor(runs["lm"][0]["evals"] ** (1.0 / P) + 1e-9)))
    grid = baselines.grid_search(problem, per_axis, span=span, batch=64, objective=fn)
    runs["grid@evals"] = [dict(cost=grid.cost, evals=grid.rollouts[-1], seconds=grid.seconds[-1])]
    log(f"[{name}] adam reference")
    adam_cfg = TuneConfig(**{**cfg0.to_dict(), "optimizer": "adam", "explore": 0, "starts": 8, "polish": 0,
                             "iterations": 3 if quick else 60, "eval_every": 5, "out": f"{scratch}/{name}_adam"})
    a = tune(adam_cfg, fresh=True, log=lambda s: None)
    a.pop("_traces")
    runs["adam (previous default)"] = [dict(cost=evaluate(_theta(a, problem)), evals=int(a["history"]["rollouts"][-1]),
                                            seconds=float(a["time_s"]["optimisation"]))]
    med = {m: _median([x["cost"] for x in v]) for m, v in runs.items()}
    ref = None
    if reference_budget:
        log(f"[{name}] reference: pycma, {reference_budget} evaluations a seed")
        ref = reference(problem, fn, reference_budget, span, seeds, [x["cost"] for v in runs.values() for x in v])
    return dict(name=name, cma=cma, config=cfg0.to_dict(), parameters=P, initial_cost=evaluate(problem.theta0), span=span,
                runs=runs, median=med, wins={"evals": med["lm"] <= med["cma-es@evals"],
                                             "time": med["lm"] <= med["cma-es@time"]}, curves=curves,
                reference=ref)


def beats(a, b) -> float:
    """The fraction of pairs (one run of a, one of b) in which a's cost is lower (ties count one half):
    the chance that a run of a ends below a run of b, the Mann-Whitney statistic over len(a) len(b)."""
    a, b = np.asarray(a, float)[:, None], np.asarray(b, float)[None, :]
    return float(np.mean((a < b) + 0.5 * (a == b)))


def table(results) -> str:
    n = len(results[0]["runs"]["lm"]) if results else 0
    which = "pycma" if results and results[0].get("cma") == "pycma" else "own"
    lines = [f"| problem | P | initial | tuner (median of {n}) | CMA-ES ({which}), equal evaluations | "
             "CMA-ES, equal time | "
             "random, equal evaluations | grid | Adam (previous default) | evaluations | tuner s | box | "
             "P(tuner < CMA-ES) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for res in results:
        m, r = res["median"], res["runs"]
        mark = lambda key: "" if m["lm"] <= m[key] else " (tuner loses)"  # noqa: E731
        p = beats([x["cost"] for x in r["lm"]], [x["cost"] for x in r["cma-es@evals"]])
        lines.append(
            f"| {res['name']} | {res['parameters']} | {res['initial_cost']:.4e} | {m['lm']:.4e} | "
            f"{m['cma-es@evals']:.4e}{mark('cma-es@evals')} | {m['cma-es@time']:.4e}{mark('cma-es@time')} | "
            f"{m['random@evals']:.4e} | {m['grid@evals']:.4e} | {m['adam (previous default)']:.4e} | "
            f"{_median([x['evals'] for x in r['lm']]):.0f} | {_median([x['seconds'] for x in r['lm']]):.1f} | "
            f"{res['span']:g} | {p:.2f} |")
    won = sum(res["wins"]["evals"] and res["wins"]["time"] for res in results)
    refs = [res for res in results if res.get("reference")]
    if refs:
        lines += ["", "| problem | reference: pycma, evaluations a seed (seeds) | its costs | lowest of any run | "
                  "half CMA-ES's median, equal evaluations | tuner median / lowest |",
                  "| --- | ---: | ---: | ---: | ---: | ---: |"]
        for res in refs:
            ref, m = res["reference"], res["median"]
            lines.append(f"| {res['name']} | {ref['budget']} ({len(ref['seeds'])}) | "
                         f"{', '.join(f'{c:.4e}' for c in ref['costs'])} | {ref['best_any']:.4e} | "
                         f"{m['cma-es@evals'] / 2:.4e} | {m['lm'] / ref['best_any']:.3f} |")
    lines.append("")
    lines.append(f"The tuner's median is at most CMA-ES's at equal evaluations and at equal time on {won} of "
                 f"{len(results)} problems.  P(tuner < CMA-ES): the fraction of pairs of runs (one of each, equal "
                 "evaluations) in which the tuner's cost is the lower.")
    return "\n".join(lines) + "\n"


def plot(results, out: str) -> str:
    cols = min(2, len(results))
    rows = -(-len(results) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 3.8 * rows), squeeze=False)
    for ax, res in zip(axes.ravel(), results):
        for m, (x, y) in res["curves"].items():
            ax.loglog(x, y, label=m, lw=2 if m.startswith("tuner") else 1.2)
        ax.set_title(f"{res['name']} ({res['parameters']} parameters), seed 0", fontsize=9)
        ax.set_xlabel("evaluations")
        ax.set_ylabel("best cost so far")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.ravel()[len(results):]:
        ax.set_visible(False)
    fig.tight_layout()
    return save_figure(fig, out, "cost_vs_rollouts.png")


def main(argv=None) -> int:
    p = parser("tuning_baselines", __doc__)
    p.add_argument("--problems", nargs="+", choices=sorted({**PROBLEMS, **EXTRA}), default=list(PROBLEMS),
                   help="problems to run (the varying_inertia ones are not in the default set)")
    p.add_argument("--cma", choices=("internal", "pycma"), default="internal",
                   help="the CMA-ES baseline: the project's own (tuning/cma.py, population 16) or pycma's "
                        "(pip install -e '.[bench]'; its default population)")
    p.add_argument("--polish", type=int, default=0,
                   help="the tuner's --polish (evaluations of its local CMA-ES after the steps); the baselines "
                        "get the same total budget")
    p.add_argument("--train-saturation", dest="train_saturation", choices=("hard", "surrogate"), default="hard",
                   help="the saturation model the tuner's derivatives see (its values, and everything judged, "
                        "are the hard clip's either way: the objective is the same function)")
    add_polish_share(p)
    p.add_argument("--restart-sigma", dest="restart_sigma", type=float, default=0.0,
                   help="the tuner's --restart-sigma (restarts of stalled starts that trail the best one; 0 = none, "
                        "the tuner's default)")
    p.add_argument("--reference", type=int, default=0, metavar="N",
                   help="also run pycma for N evaluations a seed from the initial gains: the lowest cost a long "
                        "search finds, against which '2x lower than CMA-ES' can be judged reachable; 0 = none")
    p.add_argument("--seeds", type=int, default=len(SEEDS),
                   help="seeds 0 .. N-1 for the tuner and for every baseline (medians over them); 1 to 50")
    args = p.parse_args(argv)
    if args.polish < 0:
        p.error(f"--polish must be >= 0 (got {args.polish})")
    if not 1 <= args.seeds <= 50:
        p.error(f"--seeds must be in [1, 50] (got {args.seeds})")
    if not 0 <= args.reference <= 10**6:
        p.error(f"--reference must be in [0, 1000000] (got {args.reference})")
    if not 0.0 <= args.restart_sigma <= 5.0:
        p.error(f"--restart-sigma must be in [0, 5] (got {args.restart_sigma})")
    with tempfile.TemporaryDirectory() as scratch:  # the tuner's own checkpoints and files
        results = [run_problem(n, {**PROBLEMS, **EXTRA}[n], args.quick, scratch, print, args.polish,
                               args.train_saturation, range(args.seeds), args.restart_sigma, args.cma,
                               args.polish_share, args.reference)
                   for n in args.problems]
    plot(results, args.out)
    save_json(args.out, "results.json", results)
    return report(args.out, "table.md", table(results).rstrip("\n").split("\n"))


if __name__ == "__main__":
    raise SystemExit(main())
