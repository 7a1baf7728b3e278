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
if cfg["mode"] == "naive":  # jit(vmap(scan)) of the numpy reference's textbook equations, jnp for np
    def naive(kp, kv):
        g, w, h = 9.8, jnp.pi, jnp.asarray(1e-3, dt_)

        def accel(x, tau):  # M(q) q'' = tau - V - G, the book's arm (m = a = 1), M^-1 by the 2x2 formula
            q1, q2, d1, d2 = x
            c2, s2 = jnp.cos(q2), jnp.sin(q2)
            m11, m12, m22 = 3 + 2 * c2, 1 + c2, 1.0
            b1 = tau[0] + s2 * (2 * d1 * d2 + d2**2) - 2 * g * jnp.cos(q1) - g * jnp.cos(q1 + q2)
            b2 = tau[1] - s2 * d1**2 - g * jnp.cos(q1 + q2)
            det = m11 * m22 - m12 * m12
            return jnp.stack([d1, d2, (m22 * b1 - m12 * b2) / det, (m11 * b2 - m12 * b1) / det])

        def one(kp, kv):
            def step(x, k):
                t = k * h
                e = 0.1 * jnp.stack([jnp.sin(w * t), jnp.cos(w * t)]) - x[:2]
                tau = kv * (0.1 * w * jnp.stack([jnp.cos(w * t), -jnp.sin(w * t)]) - x[2:]) + kp * e
                k1 = accel(x, tau)
                k2 = accel(x + h / 2 * k1, tau)
                k3 = accel(x + h / 2 * k2, tau)
                k4 = accel(x + h * k3, tau)
                return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), e @ e

            _, e2 = jax.lax.scan(step, jnp.asarray(ja.BOOK_X0, dt_), jnp.arange(steps))
            return jnp.mean(e2)

        return jax.vmap(one)(kp, kv)
    fn = jax.jit(naive)
elif cfg["mode"] == "forward":
    fn = jax.jit(costs)  # the cost only: XLA drops the Summary fields the cost does not read
elif cfg["mode"] == "forward_summary":  # every Summary statistic read: what an unread one would cost
    def every(kp, kv):
        s = ja.evaluate_batch(sim, ja.Gains(kp, kv), chunk_size=chunk)
        return sum(jnp.sum(jnp.reshape(jnp.asarray(getattr(s, f), dt_), (B, -1)), 1) for f in s._fields
                   if f != "extra")
    fn = jax.jit(every)
elif cfg["mode"] == "grad_reverse":
    fn = jax.jit(jax.grad(lambda kp, kv: jnp.sum(costs(kp, kv)), argnums=(0, 1)))
elif cfg["mode"].startswith("eager"):  # evaluate_batch called as the README shows it, no jit of the caller's
    fields = ("ise", "window_time") if cfg["mode"] == "eager_fields" else None

    def fn(kp, kv):
        s = ja.evaluate_batch(sim, ja.Gains(kp, kv), chunk_size=chunk, fields=fields)
        return jnp.sum(s.ise, 1) / s.window_time
else:  # forward mode: the two tangents (kp, kv) of every rollout in one pass, as the tuner's forward mode
    def fwd(kp, kv):
        one, zero = jnp.ones_like(kp), jnp.zeros_like(kp)
        tangents = (jnp.stack([one, zero]), jnp.stack([zero, one]))
        return jax.vmap(lambda a, b: jax.jvp(costs, (kp, kv), (a, b))[1])(*tangents)  # (2, B): d cost_i / d (kp_i, kv_i)
    fn = jax.jit(fwd)
t0 = time.perf_counter()
if cfg["mode"].startswith("eager"):
    out = jax.block_until_ready(fn(kp, kv))  # the first call compiles: its time is the compile row
    compile_s = time.perf_counter() - t0
else:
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
if cfg["mode"] in ("forward", "forward_summary", "naive", "eager_fields", "eager_full"):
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


C_FLAGS = (["-O3", "-march=native", "-fopenmp", "-mprefer-vector-width=512"], ["-O3", "-march=native", "-fopenmp"],
           ["-O3", "-fopenmp"], ["-O3"])


def c_probe(batch: int, steps: int, threads: int, repeats: int) -> dict:
    """Build and run experiments/c_probe.c (the same workload in C, float32) if a C compiler is present.

    Tries the flag sets of ``C_FLAGS`` in turn (512-bit vectors where the compiler takes the flag);
    returns the rate and 64 costs, or ``{"error": ...}`` when no compiler builds it.
    """
    import shutil
    import tempfile

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        return {"error": "no C compiler (set CC)"}
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c_probe.c")
    with tempfile.TemporaryDirectory() as tmp:
        exe, err = os.path.join(tmp, "c_probe"), ""
        for flags in C_FLAGS:
            build = subprocess.run([cc, *flags, "-o", exe, src, "-lm"], capture_output=True, text=True)
            if build.returncode == 0:
                break
            err = build.stderr[-500:]
        else:
            return {"error": f"{cc} could not build c_probe.c: {err}"}
        proc = subprocess.run([exe, str(batch), str(steps), str(threads), str(repeats)], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": (proc.stderr or proc.stdout)[-500:]}
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()
    out = json.loads(proc.stdout)
    median = float(np.median(out["times_s"]))
    return {"compiler": version[0] if version else cc, "flags": " ".join(flags), "batch": batch, "threads": out["threads"],
            "median_s": median, "times_s": out["times_s"], "rollout_steps_per_s": batch * steps / median,
            "costs_sample": out["costs_sample"]}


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
                   choices=["forward", "forward_summary", "grad_forward", "grad_reverse", "naive", "eager_fields",
                            "eager_full"],
                   help="forward: the cost only; forward_summary: every Summary statistic read (what the ones "
                        "a cost does not read would cost); grad_*: the gradient by forward or reverse mode; naive: "
                        "jit(vmap(scan)) of the textbook equations (also run once by --naive-batch); eager_fields / eager_full: "
                        "evaluate_batch called eagerly on inputs as a user has them, with fields=('ise', "
                        "'window_time') or every statistic (also run by --public-batch)")
    p.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    p.add_argument("--chunk", type=int, default=10_000, help="rollouts per chunk (bounds memory)")
    p.add_argument("--numpy-batch", dest="numpy_batch", type=int, default=10_000,
                   help="batch of the numpy reference, the 'x numpy' column and the cost check (0 = none)")
    p.add_argument("--arm-batch", dest="arm_batch", type=int, default=10_000,
                   help="batch of the PUMA 560 rows (float32, forward and forward-mode gradient; 0 = none)")
    p.add_argument("--arm-steps", dest="arm_steps", type=int, default=200,
                   help="RK4 steps per PUMA 560 rollout (each costs ~500x a two-link step)")
    p.add_argument("--public-batch", dest="public_batch", type=int, default=10_000,
                   help="batch of the public-path rows: the same jitted calls on inputs as a user has them "
                        "(not pre-sharded; float32, forward and forward-mode gradient; 0 = none)")
    p.add_argument("--naive-batch", dest="naive_batch", type=int, default=10_000,
                   help="batch of the naive row: jit(vmap(scan)) of the numpy reference's equations in jax.numpy, "
                        "float32, on the same devices as the forward rows (0 = none)")
    p.add_argument("--c-batch", dest="c_batch", type=int, default=10_000,
                   help="batch of the C probe (experiments/c_probe.c, float32, one thread per core; built with the "
                        "C compiler found as $CC, cc or gcc, skipped with a note if there is none; 0 = none)")
    p.add_argument("--cores", type=int, default=os.cpu_count() or 1,
                   help="CPU devices the batch is split over (one per core by default)")
    args = p.parse_args(argv)
    if args.quick:
        args.batches, args.steps, args.repeats, args.numpy_batch = [100], 200, 2, 100
        args.dtypes = ["float32"]  # each row is a process of its own: the quick run checks them, it measures nothing
        args.arm_batch, args.arm_steps, args.public_batch = 100, 20, 256
        args.naive_batch, args.c_batch = min(args.naive_batch, 100), min(args.c_batch, 100)
    if args.steps < 1 or args.repeats < 1 or args.cores < 1 or any(b < 1 for b in args.batches):
        p.error("--steps, --repeats, --cores and --batches must be >= 1")
    if min(args.naive_batch, args.c_batch, args.arm_batch, args.public_batch, args.numpy_batch) < 0:
        p.error("--naive-batch, --c-batch, --arm-batch, --public-batch and --numpy-batch must be >= 0 (0 = none)")
    npb, np_rate = {}, None
    if args.numpy_batch:
        npb = numpy_baseline(args.numpy_batch, args.steps, args.repeats)
        np_rate = args.numpy_batch * args.steps / npb["median_s"]
        print(f"numpy: batch {args.numpy_batch}: {np_rate:.3e} rollout-steps/s", flush=True)

    def off_numpy(sample):  # largest relative difference of 64 costs from numpy's, the same rollouts
        return float(np.max(np.abs(np.asarray(sample) / np.asarray(npb["costs_sample"]) - 1)))

    rows = []
    jobs = [("two_link", dtype, mode, b, args.steps, True) for dtype in args.dtypes for mode in args.modes
            for b in args.batches]
    if args.public_batch:
        jobs += [("two_link", "float32", mode, args.public_batch, args.steps, False)
                 for mode in args.modes if mode in ("forward", "grad_forward")]
        jobs += [("two_link", "float32", mode, args.public_batch, args.steps, False)
                 for mode in ("eager_fields", "eager_full") if mode not in args.modes]
    if args.naive_batch:
        jobs += [("two_link", "float32", "naive", args.naive_batch, args.steps, True)]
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
            if np_rate:
                row["ratio_to_numpy"] = row["rollout_steps_per_s"] / np_rate
            if arm == "two_link" and presharded and mode in ("forward", "naive") and b >= 8 and b == args.numpy_batch:
                row["max_rel_diff_to_numpy"] = off_numpy(r["costs_sample"])
            print(f"{arm} {dtype} {mode:12s} batch {b:>7d}{'' if presharded else ' (inputs as given)'}: "
                  f"{row['rollout_steps_per_s']:.3e} rollout-steps/s, "
                  f"compile {r['compile_s']:.2f} s, peak {r['peak_rss_mb']:.0f} MB", flush=True)
        else:
            print(f"{arm} {dtype} {mode} batch {b}: failed: {r['error'][-300:]}", flush=True)
        rows.append(row)
    cpr = None
    if args.c_batch:
        cpr = c_probe(args.c_batch, args.steps, args.cores, args.repeats)
        if "error" in cpr:
            print(f"C probe: skipped: {cpr['error']}", flush=True)
        else:
            if args.c_batch == args.numpy_batch and args.c_batch >= 8:
                cpr["max_rel_diff_to_numpy"] = off_numpy(cpr["costs_sample"])
            print(f"C probe ({cpr['flags']}) batch {args.c_batch}: {cpr['rollout_steps_per_s']:.3e} rollout-steps/s",
                  flush=True)
    import jax

    meta = {"machine": _cpu_model(), "cpus": os.cpu_count(),
            "jax": jax.__version__, "steps": args.steps, "numpy": {"batch": args.numpy_batch, **npb,
                                                                    "rollout_steps_per_s": np_rate},
            "c_probe": cpr}
    save_json(args.out, "bench.json", {"meta": meta, "rows": rows})
    lines = [f"numpy (batch {args.numpy_batch}): {np_rate:.3e} rollout-steps/s" if np_rate else "numpy: not run", "",
             "| arm | inputs | dtype | mode | batch | rollout-steps/s | x numpy | compile (s) | peak RSS (MB) | "
             "cost vs numpy |",
             "| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    inputs = lambda r: "sharded" if r["presharded"] else "as given"  # noqa: E731
    for r in rows:
        if "rollout_steps_per_s" in r:
            diff = f"{r['max_rel_diff_to_numpy']:.1e}" if "max_rel_diff_to_numpy" in r else ""
            ratio = f"{r['ratio_to_numpy']:.2f}" if "ratio_to_numpy" in r else ""
            lines.append(f"| {r['arm']} | {inputs(r)} | {r['dtype']} | {r['mode']} | {r['batch']} | "
                         f"{r['rollout_steps_per_s']:.3e} | {ratio} | {r['compile_s']:.2f} | "
                         f"{r['peak_rss_mb']:.0f} | {diff} |")
        else:
            lines.append(f"| {r['arm']} | {inputs(r)} | {r['dtype']} | {r['mode']} | {r['batch']} | failed | | | | |")
    two = {(r["mode"], r["batch"]): r.get("rollout_steps_per_s") for r in rows
           if r["arm"] == "two_link" and r["dtype"] == "float32" and r["presharded"]}
    for r in rows:
        ref = two.get((r["mode"], r["batch"]))
        if r["arm"] != "two_link" and r.get("rollout_steps_per_s") and ref:
            lines.append(f"{r['arm']} {r['mode']} at batch {r['batch']}: {ref / r['rollout_steps_per_s']:.0f}x "
                         "slower per rollout-step than the two-link arm in the same run")
    fwd32 = lambda b: two.get(("forward", b))  # noqa: E731
    for b in sorted({b for mode, b in two if mode == "naive"}):
        if two[("naive", b)] and fwd32(b):
            lines.append(f"jaxarm's forward rollout at batch {b}: {fwd32(b) / two[('naive', b)]:.1f}x the naive "
                         "jit(vmap(scan)) of the textbook equations in the same run")
    if cpr and "error" not in cpr:
        diff = f", cost vs numpy {cpr['max_rel_diff_to_numpy']:.1e}" if "max_rel_diff_to_numpy" in cpr else ""
        lines += ["", f"C probe (experiments/c_probe.c, float32, {cpr['threads']} threads, {cpr['compiler']}, "
                      f"{cpr['flags']}), batch {cpr['batch']}: {cpr['rollout_steps_per_s']:.3e} rollout-steps/s{diff}"]
        for mode in ("forward", "naive"):
            r = two.get((mode, cpr["batch"]))
            if r:
                lines.append(f"{mode} float32 at batch {cpr['batch']}: {r / cpr['rollout_steps_per_s']:.2g} of the C probe")
    elif cpr:
        lines += ["", f"C probe: skipped ({cpr['error'][:200]})"]
    lines += ["", "cost vs numpy: largest relative difference of 64 costs spread over the batch from the float64",
              "numpy implementation (forward and naive rows whose batch equals the numpy batch)."]
    return report(args.out, "bench.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
