"""Time to result: the tuner from the command line, cold and warm, with the C probe as the yardstick.

Runs ``python -m tuning.optimize`` with its defaults as a new user would, each time in a new
process: cold (an empty compilation cache of its own) and then warm (the same command again on
that cache), ``--runs`` times each, and the PUMA 560 default (``--arm puma560``) cold
``--puma-runs`` times.  Every run's wall time, the tuner's own ``time_s`` and its program counts
(``compilations``) are recorded; medians go to the table.  The C probe (``experiments/c_probe.c``,
the bench's workload: 10,000 rollouts x 10,000 steps, float32) runs in the same session, so the
table's times can be read against what this machine did that day.  Results: table.md and
results.json.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from experiments._common import parser, report, save_json

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def cli_run(args: list, cache: str, out: str) -> dict:
    env = dict(os.environ, JAXARM_CACHE=cache)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "tuning.optimize", *args, "--quiet", "--out", out], cwd=ROOT,
                          env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        return {"error": done.stderr[-2000:], "wall_s": wall}
    r = json.loads(open(os.path.join(out, "result.json")).read())
    return {"wall_s": wall, "time_s": r["time_s"], "compilations": r.get("compilations"),
            "tuned_cost": r["tuned"]["cost"], "tuned_gains": r["tuned"]["gains"]}


def main(argv=None) -> int:
    p = parser("time_to_result", __doc__)
    p.add_argument("--runs", type=int, default=3, help="cold and warm runs of the default problem")
    p.add_argument("--puma-runs", dest="puma_runs", type=int, default=1,
                   help="cold runs of --arm puma560 (0 = none; each takes minutes)")
    args = p.parse_args(argv)
    if args.runs < 1 or args.puma_runs < 0:
        p.error("--runs must be >= 1 and --puma-runs >= 0")
    quick = ["--duration", "0.5", "--iterations", "2", "--explore", "8", "--starts", "2"] if args.quick else []
    from experiments.bench import c_probe

    steps = 1000 if args.quick else 10_000
    probe = c_probe(steps, steps, os.cpu_count() or 1, 3)
    rows = {"default_cold": [], "default_warm": [], "puma_cold": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            cache = os.path.join(tmp, f"cache{i}")
            rows["default_cold"].append(cli_run(quick, cache, os.path.join(tmp, f"cold{i}")))
            rows["default_warm"].append(cli_run(quick, cache, os.path.join(tmp, f"warm{i}")))
            print(f"run {i}: cold {rows['default_cold'][-1]['wall_s']:.1f} s, "
                  f"warm {rows['default_warm'][-1]['wall_s']:.1f} s", flush=True)
        puma = ["--arm", "puma560"] + (quick or [])
        for i in range(args.puma_runs):
            rows["puma_cold"].append(cli_run(puma, os.path.join(tmp, f"pcache{i}"), os.path.join(tmp, f"puma{i}")))
            print(f"puma {i}: cold {rows['puma_cold'][-1]['wall_s']:.1f} s", flush=True)
    save_json(args.out, "results.json", {"c_probe": probe, "runs": rows, "quick": args.quick, "steps": steps})
    code = report(args.out, "table.md", table(rows, probe, steps))
    return 1 if any("error" in r for rs in rows.values() for r in rs) else code


def table(rows: dict, probe: dict, steps: int) -> list:
    """The Markdown table of :func:`main`'s runs (medians over the runs that finished)."""
    med = lambda rs, f: float(np.median([f(r) for r in rs])) if rs else float("nan")  # noqa: E731
    lines = ["| run | runs | wall s (median) | in the tuner s | compiling s | optimising s | compiled | loaded |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, all_rs in rows.items():
        rs = [r for r in all_rs if "error" not in r]
        failed = len(all_rs) - len(rs)
        if failed:
            lines.append(f"| {name} | {failed} | did not finish: {all_rs[0].get('error', '')[-200:]!r} | | | | | |")
        if not rs:
            continue
        lines.append(f"| {name} | {len(rs)} | {med(rs, lambda r: r['wall_s']):.1f} | "
                     f"{med(rs, lambda r: r['time_s']['total']):.1f} | {med(rs, lambda r: r['time_s']['compile']):.1f} | "
                     f"{med(rs, lambda r: r['time_s']['optimisation']):.1f} | "
                     f"{med(rs, lambda r: r['compilations']['compiled']):.0f} | "
                     f"{med(rs, lambda r: r['compilations']['loaded_from_cache']):.0f} |")
    done = [r for r in rows["default_cold"] + rows["default_warm"] if "error" not in r]
    same = all(r["tuned_gains"] == done[0]["tuned_gains"] for r in done) if done else False
    lines += ["", f"every default run gave the same tuned gains: {same}"]
    if "median_s" in probe:
        lines.append(f"C probe in the same session: {probe['batch']} rollouts x {steps} steps in "
                     f"{probe['median_s']:.3f} s ({probe['rollout_steps_per_s']:.3e} rollout-steps/s)")
    else:
        lines.append(f"C probe: {probe.get('error')}")
    return lines


if __name__ == "__main__":
    sys.exit(main())
