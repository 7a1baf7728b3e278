"""Gains on the real loop: the book's, the old default tuner's and a classical critically damped choice.

Three PID gain sets for the book's arm and trajectory (x0 = (0.1, 0, 0, 0),
+-35 N m), each on the ideal 1 kHz loop and on the loop a drive really
closes: a 16-bit encoder with the rate estimated from filtered differences,
one and two samples of measurement delay, a 2 ms control period, a lighter
and a heavier payload (the heavier one needs more torque than +-35 N m gives:
:func:`jaxarm.analysis.feasibility` says so), no torque limit, and all of the first three at once.  For every
(gains, loop) pair: the tracking MSE, the applied torque's variation per
second and chatter share (jumps larger than half the limit per sample), and
the sampled-loop margins that :func:`jaxarm.analysis.loop_margins` predicts
for that loop (worst case over the arm's inertia range).

The gain sets:

* book: kp = 2500, kv = 100, ki = 1000 (Example 3.4-4);
* old default tuned: kp = 4323.4, kv = 468.61, ki = 2957, what
  ``python -m tuning.optimize`` returned with its plain MSE objective;
* critically damped: per joint, the PID triple pole J (s + wn)^3 of the
  decoupled model (3.4-61) at wn = 8 rad/s with J the constant inertia
  (3, 1) kg m^2: kv = 3 J wn, kp = 3 J wn^2, ki = J wn^3.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

import jaxarm as ja
from experiments._common import parser, plt, report, save_figure, save_json
from jaxarm import analysis

WN = 8.0  # at 10 rad/s and above ki = J wn^3 winds the integrator up against the +-35 N m limit
J_CONST = np.array([3.0, 1.0])
GAIN_SETS = {
    "book": ja.Gains(2500.0, 100.0, 1000.0),
    "old default tuned": ja.Gains(4323.4, 468.61, 2957.0),
    "critically damped": ja.Gains(3 * J_CONST * WN**2, 3 * J_CONST * WN, J_CONST * WN**3),
}
ENCODER = ja.Sensor(quantum=2 * math.pi / 2**16, velocity="difference", rate_pole=0.5)


def loops(base: ja.Simulation) -> dict:
    r = dataclasses.replace
    return {
        "ideal 1 kHz": base,
        "16-bit encoder, rate from differences": r(base, sensor=ENCODER),
        "1-sample delay": r(base, sensor=ja.Sensor(delay=1)),
        "2-sample delay": r(base, sensor=ja.Sensor(delay=2)),
        "T = 2 ms": r(base, control_period=2e-3),
        "payload -50 % (m2 = 0.5 kg)": r(base, plant=ja.TwoLinkArm(m2=0.5)),
        "payload +20 % (m2 = 1.2 kg): infeasible": r(base, plant=ja.TwoLinkArm(m2=1.2)),
        "no torque limit": r(base, u_max=math.inf),
        "encoder + 1-sample delay + T = 2 ms": r(base, sensor=dataclasses.replace(ENCODER, delay=1),
                                                 control_period=2e-3),
    }


def main(argv=None) -> int:
    p = parser("real_loop", __doc__.split("\n\n")[0])
    args = p.parse_args(argv)
    duration = 2.0 if args.quick else 10.0
    base = ja.book_simulation(ja.classical_pid, u_max=35.0, duration=duration)
    results, traces = {}, {}
    for gname, gains in GAIN_SETS.items():
        results[gname] = {}
        for lname, sim in loops(base).items():
            tr = ja.rollout(sim, gains)
            s = tr.summary
            m = analysis.loop_margins(sim, gains)
            results[gname][lname] = {
                "mse": float(np.sum(s.ise) / float(s.window_time)),
                "torque_variation": np.asarray(s.torque_variation).tolist(),
                "chatter": np.asarray(s.chatter).tolist(),
                "peak_applied": np.asarray(s.peak_applied).tolist(),
                "diverged": bool(s.diverged),
                "gain_margin": float(np.min(m["gain_margin"])),
                "delay_margin_samples": int(np.min(m["delay_margin"])),
                "spectral_radius": float(np.max(m["spectral_radius"])),
                "feasibility": analysis.feasibility(sim),
            }
            if lname in ("ideal 1 kHz", "encoder + 1-sample delay + T = 2 ms"):
                traces[(gname, lname)] = tr
    save_json(args.out, "results.json", {"duration_s": duration, "gains": {
        k: {f: np.asarray(getattr(g, f)).tolist() for f in ("kp", "kv", "ki")} for k, g in GAIN_SETS.items()},
        "results": results})
    figure(traces, results, args.out)
    lines = [
        f"Book arm and trajectory, x0 = (0.1, 0, 0, 0), +-35 N m, {duration:g} s. MSE in rad^2 (diverged runs:"
        " 'diverged'); TV: applied-torque variation, N m/s, joint 1 / joint 2; chatter: share of samples whose"
        " torque jumps by more than 17.5 N m, worst joint; GM / DM: sampled-loop gain margin and delay margin"
        " (extra samples; -1 = unstable as it is), worst over the arm's inertia range.",
        "",
        "| loop | " + " | ".join(GAIN_SETS) + " |",
        "| --- |" + " --- |" * len(GAIN_SETS),
    ]
    for lname in loops(base):
        cells = []
        for gname in GAIN_SETS:
            r = results[gname][lname]
            mse = "diverged" if r["diverged"] else f"{r['mse']:.2e}"
            tv = " / ".join(f"{v:.0f}" for v in r["torque_variation"])
            cells.append(f"MSE {mse}, TV {tv}, chatter {100 * max(r['chatter']):.0f} %, "
                         f"GM {r['gain_margin']:.2f}, DM {r['delay_margin_samples']}")
        lines.append(f"| {lname} | " + " | ".join(cells) + " |")
    return report(args.out, "table.md", lines)


def figure(traces, results, out):
    names = list(GAIN_SETS)
    fig, axes = plt.subplots(2, len(names), figsize=(13, 6.5), sharey="row")
    for col, gname in enumerate(names):
        for row, lname in enumerate(("ideal 1 kHz", "encoder + 1-sample delay + T = 2 ms")):
            tr = traces[(gname, lname)]
            t = np.asarray(tr.t)
            w = (t >= 1.0) & (t < 1.05)
            ax = axes[row, col]
            for j in range(2):
                ax.step(t[w], np.asarray(tr.u_applied)[w, j], where="post", color=f"C{j}", lw=0.9,
                        label=f"tau{j + 1}")
            for s in (1, -1):
                ax.axhline(35 * s, color="k", lw=0.6, ls="--")
            r = results[gname][lname]
            state = "diverged" if r["diverged"] else f"MSE {r['mse']:.2e}"
            ax.set_title(f"{gname}, {lname}\n{state}, TV {sum(r['torque_variation']):.0f} N m/s, "
                         f"GM {r['gain_margin']:.2f}", fontsize=8)
            ax.set_xlabel("time (s)")
            ax.grid(alpha=0.3)
        axes[0, col].legend(loc="upper right", fontsize=7)
    axes[0, 0].set_ylabel("applied torque (N m)")
    axes[1, 0].set_ylabel("applied torque (N m)")
    fig.suptitle("Applied torque over 50 ms (from t = 1 s): the ideal loop and a real one")
    fig.tight_layout()
    save_figure(fig, out, "torque_zoom.png")


if __name__ == "__main__":
    raise SystemExit(main())
