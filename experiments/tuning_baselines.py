"""Gradient tuning against grid search, random search and CMA-ES.

Every method searches the same log-gain parametrisation and is judged on the
same cost of the hard-saturation model.  Compared at equal numbers of
rollouts (a forward-mode value-and-gradient counts as 1 + P rollouts) and at
equal wall time (compilation excluded for every method).
"""

from __future__ import annotations

import math
import tempfile

import numpy as np

from experiments._common import parser, plt, report, save_figure, save_json
from tuning import baselines
from tuning.config import PLAIN, TuneConfig
from tuning.problem import build_problem
from tuning.tuner import tune

PROBLEMS = {
    "book_pid_35Nm": dict(),
    "pd_gravity_per_joint_35Nm": dict(law="pd_gravity", per_joint=True, kp=[100.0], kv=[20.0]),
    "book_pid_per_joint_35Nm": dict(per_joint=True),
    "ex342_disturbance_pid_ct": dict(law="pid_computed_torque", disturbance=[1.0], kp=[100.0], kv=[20.0],
                                     ki=[500.0], u_max=[math.inf]),
}


def run_problem(name: str, overrides: dict, quick: bool, scratch: str, log):
    # the plain tracking problems: one loop, no margin constraints (the robust default is not compared yet)
    base = dict(eval_every=1, out=f"{scratch}/tuner_{name}", grad_mode="forward", **PLAIN)
    if quick:
        base.update(horizon=1.0, iterations=6, starts=2)
    cfg = TuneConfig(**{**base, **overrides})
    log(f"[{name}] gradient tuner")
    r = tune(cfg, fresh=True, log=lambda s: None)
    r.pop("_traces")
    problem = build_problem(cfg)
    P = problem.space.size
    budget = r["history"]["rollouts"][-1]
    seconds = r["time_s"]["optimisation"]
    h = r["history"]
    ev_best = np.minimum.accumulate(np.min(np.asarray(h["eval_cost"]), axis=1))
    ev_rollouts = [cfg.starts] + [h["rollouts"][i - 1] for i in h["eval_iteration"][1:]]
    curves = {"gradient (adam)": (ev_rollouts, ev_best.tolist())}
    rows = [dict(method="gradient (adam)", budget="-", rollouts=budget, seconds=seconds, cost=r["tuned"]["cost"])]
    batch = 64 if quick else 256
    per_axis = max(2, int(math.floor(budget ** (1.0 / P) + 1e-9)))
    log(f"[{name}] baselines at {budget} rollouts")
    runs = {
        "grid": baselines.grid_search(problem, per_axis, batch=batch),
        "random": baselines.random_search(problem, budget=budget, batch=batch, seed=cfg.seed),
        "cma-es": baselines.cma_es(problem, budget=budget, popsize=16, seed=cfg.seed),
    }
    for m, res in runs.items():
        rows.append(dict(method=m, budget="rollouts", rollouts=res.rollouts[-1], seconds=res.seconds[-1], cost=res.cost))
        curves[m] = (res.rollouts, res.best_cost)
    log(f"[{name}] baselines at {seconds:.1f} s")
    rate = runs["random"].rollouts[-1] / max(runs["random"].seconds[-1], 1e-9)
    timed = {
        "grid": baselines.grid_search(problem, max(2, int((rate * seconds) ** (1.0 / P))), batch=batch),
        "random": baselines.random_search(problem, seconds=seconds, batch=batch, seed=cfg.seed + 1),
        "cma-es": baselines.cma_es(problem, seconds=seconds, popsize=16, seed=cfg.seed + 1),
    }
    for m, res in timed.items():
        rows.append(dict(method=m, budget="wall time", rollouts=res.rollouts[-1], seconds=res.seconds[-1], cost=res.cost))
    return dict(name=name, config=cfg.to_dict(), parameters=P, initial_cost=r["initial"]["cost"],
                tuned_gains=r["tuned"]["gains"], rows=rows, curves=curves)


def table(results) -> str:
    lines = []
    for res in results:
        lines.append(f"\n### {res['name']} ({res['parameters']} parameters, initial cost {res['initial_cost']:.4e})\n")
        lines.append("| method | equal | rollouts | seconds | best cost | vs initial |")
        lines.append("| --- | --- | ---: | ---: | ---: | ---: |")
        for row in res["rows"]:
            lines.append(f"| {row['method']} | {row['budget']} | {row['rollouts']} | {row['seconds']:.2f} | "
                         f"{row['cost']:.4e} | {res['initial_cost'] / row['cost']:.2f}x |")
    return "\n".join(lines) + "\n"


def plot(results, out: str) -> str:
    cols = min(2, len(results))
    rows = -(-len(results) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 4.2 * rows), squeeze=False)
    for ax, res in zip(axes.ravel(), results):
        for m, (x, y) in res["curves"].items():
            ax.loglog(x, y, label=m, lw=2 if m.startswith("gradient") else 1.2)
        ax.set_title(f"{res['name']} ({res['parameters']} parameters)", fontsize=9)
        ax.set_xlabel("rollouts")
        ax.set_ylabel("best cost so far (hard-limit model)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.ravel()[len(results):]:
        ax.set_visible(False)
    fig.tight_layout()
    return save_figure(fig, out, "cost_vs_rollouts.png")


def main(argv=None) -> int:
    p = parser("tuning_baselines", __doc__)
    p.add_argument("--problems", nargs="+", choices=sorted(PROBLEMS), default=sorted(PROBLEMS))
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:  # the tuner's own checkpoints and files
        results = [run_problem(n, PROBLEMS[n], args.quick, scratch, print) for n in args.problems]
    plot(results, args.out)
    save_json(args.out, "results.json", results)
    return report(args.out, "table.md", table(results).rstrip("\n").split("\n"))


if __name__ == "__main__":
    raise SystemExit(main())
