"""Noise to torque: what a 12-bit encoder and 1 mrad of position noise do to the applied torque of the book's
gains, the default run's tuned gains and gains tuned with the noise-step bound (--max-noise-step 0.19).

Each gain set runs the book problem's nominal loop (10 s, +-35 N m, 1 kHz) with the encoder and the noise in
the loop, over four noise seeds.  Measured per joint: the applied torque's variation (N m/s), the share of
control samples whose applied torque jumps by more than half the limit, and the noiseless nominal loop's MSE;
beside them the linear loop's prediction of the RMS torque step (jaxarm.analysis.loop_noise), which the
bound constrains and saturation caps in the rollout.
"""

from __future__ import annotations

import dataclasses
import tempfile

import jax
import numpy as np

from experiments._common import parser, plt, report, save_figure, save_json

ENCODER = 2 * np.pi / 4096  # 12 bits: 1.53 mrad
NOISE = 1e-3
BOUND = 0.19  # --max-noise-step: about 1 % of steps beyond half the limit, were they Gaussian
SEEDS = 4


def main(argv=None) -> int:
    p = parser("noise_to_torque", __doc__)
    args = p.parse_args(argv)
    import jaxarm as ja
    from jaxarm import analysis
    from tuning.build import build_simulation
    from tuning.config import TuneConfig
    from tuning.tuner import tune

    budget = dict(duration=2.0, iterations=3, explore=8, starts=2) if args.quick else {}
    quiet = lambda *a, **k: None  # noqa: E731
    sets = {"book": None}
    for name, extra in (("default tuned", {}), (f"tuned, max_noise_step {BOUND:g}", {"max_noise_step": BOUND})):
        with tempfile.TemporaryDirectory() as scratch:  # the tuner's checkpoint: not a result
            r = tune(TuneConfig(out=scratch, **budget, **extra), fresh=True, log=quiet)
        sets[name] = r["tuned"]["gains"]
    base = TuneConfig(**{k: v for k, v in budget.items() if k == "duration"})
    book = ja.Gains(*(np.broadcast_to(np.asarray(getattr(base, k), float), (2,)) for k in ("kp", "kv", "ki")))
    clean = build_simulation(base, "hard")
    noisy = build_simulation(dataclasses.replace(base, quantum=ENCODER, noise_std=NOISE), "hard")
    u_max = np.broadcast_to(np.asarray(clean.u_max, float), (2,))
    rows, traces = {}, {}
    for name, g in sets.items():
        gains = book if g is None else ja.Gains(*(np.asarray(g[k], float) for k in ("kp", "kv", "ki")))
        s = ja.rollout(clean, gains).summary
        mse = float(np.sum(np.asarray(s.ise)) / float(s.window_time))
        tv, jumps = [], []
        for seed in range(SEEDS):
            tr = ja.rollout(dataclasses.replace(noisy, key=jax.random.PRNGKey(seed)), gains)
            u = np.asarray(tr.u_applied)[::int(round(noisy.period / noisy.dt))]
            du = np.abs(np.diff(u, axis=0))
            tv.append(np.asarray(tr.summary.torque_variation))
            jumps.append(np.mean(du > u_max / 2, axis=0))
            if seed == 0:
                traces[name] = (np.asarray(tr.t), np.asarray(tr.u_applied))
        lin = analysis.loop_noise(clean, gains, noise_std=NOISE, quantum=ENCODER)
        rows[name] = {"gains": {k: np.asarray(getattr(gains, k)).tolist() for k in ("kp", "kv", "ki")},
                      "nominal_mse": mse, "torque_variation": np.mean(tv, axis=0).tolist(),
                      "jump_share": np.mean(jumps, axis=0).tolist(), "linear_du_rms": lin["du_rms"].tolist()}
    ref = rows["book"]["torque_variation"][0]
    for r in rows.values():
        r["tv1_over_book"] = r["torque_variation"][0] / ref
    save_json(args.out, "results.json", {"encoder_rad": ENCODER, "noise_std_rad": NOISE, "seeds": SEEDS,
                                         "u_max": u_max.tolist(), "sets": rows})
    fig, ax = plt.subplots(figsize=(9, 3.6))
    for c, (name, (t, u)) in enumerate(traces.items()):
        win = (t >= 5.0) & (t < 5.2) if t[-1] > 5.2 else t < 0.2
        ax.plot(t[win], u[win, 0], f"C{c}-", lw=0.8, label=name)
    ax.axhline(u_max[0], color="k", lw=0.6, ls="--")
    ax.axhline(-u_max[0], color="k", lw=0.6, ls="--")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("joint 1 applied torque (N m)")
    ax.set_title("12-bit encoder and 1 mrad noise in the loop: joint 1's applied torque, 0.2 s", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, args.out, "torque.png")
    lines = ["| gains | nominal MSE | joint-1 TV (N m/s) | TV / book's | steps > half the limit (joint 1, 2) | "
             "linear-loop step RMS (N m) |", "| --- | --- | --- | --- | --- | --- |"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['nominal_mse']:.3e} | {r['torque_variation'][0]:.0f} | {r['tv1_over_book']:.2f} | "
                     f"{100 * r['jump_share'][0]:.2f} %, {100 * r['jump_share'][1]:.2f} % | "
                     f"{r['linear_du_rms'][0]:.2f}, {r['linear_du_rms'][1]:.2f} |")
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
