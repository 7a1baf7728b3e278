"""Benchmark of the rollout and its gradient: python -m experiments.bench

Workload: the book's two-link arm, classical PD, the book's sinusoid, dt = 1 ms
RK4, one (kp, kv) pair per rollout, cost = mean squared tracking error.  For
each batch size, mode (forward cost / gradient of the summed cost with
respect to every gain of every rollout, forward or reverse mode) and dtype it
reports rollout-steps per second (median of --repeats runs after
compilation and one untimed run), compile time (tracing, lowering and XLA
compilation of the jitted function) and peak memory;
each configuration runs in its own process, so peak memory is that
configuration's.  The plain numpy
implementation of the same workload (experiments/numpy_reference.py) is
measured in the same run, and every JAX cost is compared with it.  The PUMA 560
rows (--arm-batch, float32, forward and forward-mode gradient, classical PD
about the arm's home pose) measure the general serial-chain dynamics on the
same machine in the same run; the public-path rows (--public-batch) run the
same jitted calls on inputs as a user has them (on one device: evaluate_batch
splits the batch inside jit by a sharding constraint) rather than pre-sharded.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

from experiments._common import parser, report, save_json

CHILD = r"""
import json, resource, sys, time
import numpy as np
cfg = json.loads(sys.argv[1])
from jaxarm.parallel import use_host_cores
use_host_cores(cfg["cores"])
import jax, jax.numpy as jnp
if cfg["dtype"] == "float64":
    jax.config.update("jax_enable_x64", True)
import jaxarm as ja
from jaxarm.parallel import batch_sharding
from jaxarm.batch import MIN_PER_DEVICE
B, steps = cfg["batch"], cfg["steps"]
if cfg.get("arm", "two_link") == "two_link":
    sim = ja.Simulation(ja.classical_pd, x0=ja.BOOK_X0, dt=1e-3, duration=steps * 1e-3, dtype=cfg["dtype"])
else:  # a bundled arm about its home pose, the tuner's default motion for it
    import warnings
    from jaxarm import models
    from tuning.arms import HOME
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arm = models.bundled(cfg["arm"])
    n = arm.n_joints
    traj = ja.Sinusoid(amplitude=np.full(n, 0.1), period=2.0, phase=(np.arange(n) % 2) * np.pi / 2,
                       offset=np.asarray(HOME[cfg["arm"]]))
    sim = ja.Simulation(ja.classical_pd, plant=arm, trajectory=traj, dt=1e-3, duration=steps * 1e-3,
                        dtype=cfg["dtype"])
dt_ = jnp.float64 if cfg["dtype"] == "float64" else jnp.float32
kp = jnp.asarray(np.logspace(2, 3.4, B), dt_)
kv = 2 * jnp.sqrt(kp)
chunk = cfg["chunk"]
def costs(kp, kv):
    s = ja.evaluate_batch(sim, ja.Gains(kp, kv), chunk_size=chunk)
    return jnp.sum(s.ise, 1) / s.window_time
# The batch is split over the CPU devices (one per core) by sharding the inputs;
# every mode is one jitted function, as the tuner calls it.
sharding = batch_sharding(B) if B >= 2 * MIN_PER_DEVICE else None
if sharding is not None and cfg.get("presharded", True):  # else: the inputs as a user has them
    kp, kv = jax.device_put(kp, sharding), jax.device_put(kv, sharding)
if cfg["mode"] == "forward":
    fn = jax.jit(costs)  # the cost only: XLA drops the Summary fields the cost does not read
elif cfg["mode"] == "forward_summary":  # every Summary statistic read: what an unread one would cost
    def every(kp, kv):
        s = ja.evaluate_batch(sim, ja.Gains(kp, kv), chunk_size=chunk)
        return sum(jnp.sum(jnp.reshape(jnp.asarray(getattr(s, f), dt_), (B, -1)), 1) for f in s._fields
                   if f != "extra")
    fn = jax.jit(every)
elif cfg["mode"] == "grad_reverse":
    fn = jax.jit(jax.grad(lambda kp, kv: jnp.sum(costs(kp, kv)), argnums=(0, 1)))
else:  # forward mode: the two tangents (kp, kv) of every rollout in one pass, as the tuner's forward mode
    def fwd(kp, kv):
        one, zero = jnp.ones_like(kp), jnp.zeros_like(kp)
        tangents = (jnp.stack([one, zero]), jnp.stack([zero, one]))
        return jax.vmap(lambda a, b: jax.jvp(costs, (kp, kv), (a, b))[1])(*tangents)  # (2, B): d cost_i / d (kp_i, kv_i)
    fn = jax.jit(fwd)
t0 = time.perf_counter()
fn = fn.lower(kp, kv).compile()  # tracing, lowering and XLA compilation
compile_s = time.perf_counter() - t0
out = jax.block_until_ready(fn(kp, kv))  # a first run, not timed
times = []
for _ in range(cfg["repeats"]):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(kp, kv))
    times.append(time.perf_counter() - t0)
res = {"compile_s": compile_s, "times_s": times, "median_s": float(np.median(times)),
       "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
if cfg["mode"] in ("forward", "forward_summary"):
    res["costs_sample"] = np.asarray(out, float)[np.linspace(0, B - 1, min(B, 64)).astype(int)].tolist()
    res["finite"] = bool(np.all(np.isfinite(np.asarray(out))))
else:
    res["finite"] = bool(all(np.all(np.isfinite(np.asarray(o))) for o in out))
print("RESULT " + json.dumps(res))
"""


def run_child(cfg: dict) -> dict:
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(cfg)], capture_output=True, text=True, env=env,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    return {"error": (proc.stderr or proc.stdout)[-2000:]}


def numpy_baseline(batch: int, steps: int, repeats: int):
    from experiments.numpy_reference import pd_mse

    kp = np.logspace(2, 3.4, batch)
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = pd_mse(kp, 2 * np.sqrt(kp), steps=steps)
        times.append(time.perf_counter() - t0)
    sample = np.linspace(0, batch - 1, min(batch, 64)).astype(int)  # the same rollouts as the JAX sample
    return {"median_s": float(np.median(times)), "times_s": times, "costs_sample": out[sample].tolist()}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        names = [ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")]
        return (names[0] if names else platform.machine()) + (" (AVX-512)" if "avx512f" in info else "")
    except OSError:
        return platform.processor() or platform.machine()


def main(argv=None) -> int:
    p = parser("bench", __doc__)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 100, 1000, 10_000, 100_000])
    p.add_argument("--steps", type=int, default=10_000, help="RK4 steps per rollout (10 s at 1 ms)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--modes", nargs="+", default=["forward", "grad_forward", "grad_reverse"],
                   choices=["forward", "forward_summary", "grad_forward", "grad_reverse"],
                   help="forward: the cost only; forward_summary: every Summary statistic read (what the ones "
                        "a cost does not read would cost); grad_*: the gradient by forward or reverse mode")
    p.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    p.add_argument("--chunk", type=int, default=10_000, help="rollouts per chunk (bounds memory)")
    p.add_argument("--numpy-batch", dest="numpy_batch", type=int, default=10_000)
    p.add_argument("--arm-batch", dest="arm_batch", type=int, default=10_000,
                   help="batch of the PUMA 560 rows (float32, forward and forward-mode gradient; 0 = none)")
    p.add_argument("--arm-steps", dest="arm_steps", type=int, default=200,
                   help="RK4 steps per PUMA 560 rollout (each costs ~500x a two-link step)")
    p.add_argument("--public-batch", dest="public_batch", type=int, default=10_000,
                   help="batch of the public-path rows: the same jitted calls on inputs as a user has them "
                        "(not pre-sharded; float32, forward and forward-mode gradient; 0 = none)")
    p.add_argument("--cores", type=int, default=os.cpu_count() or 1,
                   help="CPU devices the batch is split over (one per core by default)")
    args = p.parse_args(argv)
    if args.quick:
        args.batches, args.steps, args.repeats, args.numpy_batch = [1, 100], 200, 2, 100
        args.arm_batch, args.arm_steps, args.public_batch = 100, 20, 256
    if args.steps < 1 or args.repeats < 1 or args.cores < 1 or any(b < 1 for b in args.batches):
        p.error("--steps, --repeats, --cores and --batches must be >= 1")
    npb = numpy_baseline(args.numpy_batch, args.steps, args.repeats)
    np_rate = args.numpy_batch * args.steps / npb["median_s"]
    print(f"numpy: batch {args.numpy_batch}: {np_rate:.3e} rollout-steps/s", flush=True)
    rows = []
    jobs = [("two_link", dtype, mode, b, args.steps, True) for dtype in args.dtypes for mode in args.modes
            for b in args.batches]
    if args.public_batch:
        jobs += [("two_link", "float32", mode, args.public_batch, args.steps, False)
                 for mode in args.modes if mode in ("forward", "grad_forward")]
    if args.arm_batch:
        jobs += [("puma560", "float32", mode, args.arm_batch, args.arm_steps, True)
                 for mode in args.modes if mode in ("forward", "grad_forward")]
    for arm, dtype, mode, b, steps, presharded in jobs:
        cfg = dict(arm=arm, batch=b, steps=steps, mode=mode, dtype=dtype, repeats=args.repeats,
                   chunk=min(args.chunk, b), cores=args.cores, presharded=presharded)
        r = run_child(cfg)
        row = {**cfg, **r}
        if "median_s" in r:
            row["rollout_steps_per_s"] = b * steps / r["median_s"]
            row["ratio_to_numpy"] = row["rollout_steps_per_s"] / np_rate
            if arm == "two_link" and presharded and mode == "forward" and b >= 8 and b == args.numpy_batch:
                row["max_rel_diff_to_numpy"] = float(np.max(np.abs(np.asarray(r["costs_sample"]) /
                                                                   np.asarray(npb["costs_sample"]) - 1)))
            print(f"{arm} {dtype} {mode:12s} batch {b:>7d}{'' if presharded else ' (inputs as given)'}: "
                  f"{row['rollout_steps_per_s']:.3e} rollout-steps/s, "
                  f"compile {r['compile_s']:.2f} s, peak {r['peak_rss_mb']:.0f} MB", flush=True)
        else:
            print(f"{arm} {dtype} {mode} batch {b}: failed: {r['error'][-300:]}", flush=True)
        rows.append(row)
    import jax

    meta = {"machine": _cpu_model(), "cpus": os.cpu_count(),
            "jax": jax.__version__, "steps": args.steps, "numpy": {"batch": args.numpy_batch, **npb,
                                                                    "rollout_steps_per_s": np_rate}}
    save_json(args.out, "bench.json", {"meta": meta, "rows": rows})
    lines = [f"numpy (batch {args.numpy_batch}): {np_rate:.3e} rollout-steps/s", "",
             "| arm | inputs | dtype | mode | batch | rollout-steps/s | x numpy | compile (s) | peak RSS (MB) | "
             "cost vs numpy |",
             "| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    inputs = lambda r: "sharded" if r["presharded"] else "as given"  # noqa: E731
    for r in rows:
        if "rollout_steps_per_s" in r:
            diff = f"{r['max_rel_diff_to_numpy']:.1e}" if "max_rel_diff_to_numpy" in r else ""
            lines.append(f"| {r['arm']} | {inputs(r)} | {r['dtype']} | {r['mode']} | {r['batch']} | "
                         f"{r['rollout_steps_per_s']:.3e} | "
                         f"{r['ratio_to_numpy']:.2f} | {r['compile_s']:.2f} | {r['peak_rss_mb']:.0f} | {diff} |")
        else:
            lines.append(f"| {r['arm']} | {inputs(r)} | {r['dtype']} | {r['mode']} | {r['batch']} | failed | | | | |")
    two = {(r["mode"], r["batch"]): r.get("rollout_steps_per_s") for r in rows
           if r["arm"] == "two_link" and r["dtype"] == "float32" and r["presharded"]}
    for r in rows:
        ref = two.get((r["mode"], r["batch"]))
        if r["arm"] != "two_link" and r.get("rollout_steps_per_s") and ref:
            lines.append(f"{r['arm']} {r['mode']} at batch {r['batch']}: {ref / r['rollout_steps_per_s']:.0f}x "
                         "slower per rollout-step than the two-link arm in the same run")
    lines += ["", "cost vs numpy: largest relative difference of 64 costs spread over the batch from the float64",
              "numpy implementation (forward rows whose batch equals the numpy batch)."]
    return report(args.out, "bench.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
