"""Example 3.4-4 reproduced: classical PD and PID joint control, torque limits, anti-windup.

Runs the book's cases on the book's arm and trajectory (dt = 1 ms, 10 s) from
both natural initial states -- the book's x0 = (0.1, 0, 0, 0) (inferred) and
on the trajectory -- draws Figs 3.4-13 ... 3.4-17, and puts each statement
of the text beside the simulated numbers with a verdict computed from them.
"""

from __future__ import annotations

import math

import numpy as np

import jaxarm as ja
from experiments._common import parser, plt, report, save_figure, save_json

PERIOD = 2.0
PID = ja.Gains(2500.0, 100.0, 1000.0)


def cases(on_trajectory: bool, duration: float):
    x0 = None if on_trajectory else ja.BOOK_X0
    base = lambda law, u_max=math.inf: ja.Simulation(law, x0=x0, duration=duration, u_max=u_max)
    c = {}
    for wn in (10, 25, 50):
        c[f"PD wn={wn}"] = (base(ja.classical_pd), ja.Gains.critical(float(wn)))
        c[f"PD-gravity wn={wn}"] = (base(ja.pd_gravity), ja.Gains.critical(float(wn)))
    c["PID"] = (base(ja.classical_pid), PID)
    c["PID +-35"] = (base(ja.classical_pid, 35.0), PID)
    c["PID +-35 clamping"] = (base(ja.clamping(ja.classical_pid), 35.0), PID)
    c["PID +-35 back-calculation"] = (base(ja.back_calculation(ja.classical_pid, 0.05), 35.0), PID)
    c["PID +-35 observer a=0.9"] = (base(ja.observer_polynomial(ja.classical_pid, 0.9), 35.0), PID)
    c["PD wn=50 +-35"] = (base(ja.classical_pd, 35.0), ja.Gains.critical(50.0))
    c["computed torque wn=10"] = (base(ja.pd_computed_torque), ja.Gains.critical(10.0))
    return c


def stats(tr, duration):
    t, e, u = np.asarray(tr.t), np.asarray(tr.e), np.asarray(tr.u_applied)
    late = t >= duration - 2 * PERIOD
    periods = int(round(duration / PERIOD))
    dc = [np.mean(e[(t >= k * PERIOD) & (t < (k + 1) * PERIOD)], axis=0).tolist() for k in range(periods)]
    return {
        "max_abs_error": np.max(np.abs(e), axis=0).tolist(),
        "rms_error_after_2s": np.sqrt(np.mean(e[t >= 2.0] ** 2, axis=0)).tolist(),
        "dc_error_last_2_periods": np.mean(e[late], axis=0).tolist(),
        "ac_error_last_2_periods": np.std(e[late], axis=0).tolist(),
        "dc_error_per_period": dc,
        "max_torque": np.max(np.asarray(tr.u_cmd), axis=0).tolist(),
        "min_torque": np.min(np.asarray(tr.u_cmd), axis=0).tolist(),
        "max_applied_torque": np.max(u, axis=0).tolist(),
        "max_error_after_0.6s": float(np.max(np.abs(e[t > 0.6]))),
        "diverged": bool(tr.summary.diverged),
    }


def claims(S):
    """Each statement of the text, the numbers that test it, the criterion, and a verdict from those numbers."""
    rows = []

    def add(claim, numbers, criterion, verdict):
        rows.append({"claim": claim, "simulated": numbers, "criterion": criterion, "verdict": verdict})

    yes = lambda ok: "agrees" if ok else "disagrees"
    pd = {wn: S[f"PD wn={wn}"] for wn in (10, 25, 50)}
    dc = {wn: np.abs(pd[wn]["dc_error_last_2_periods"]) for wn in pd}
    ac = {wn: np.asarray(pd[wn]["ac_error_last_2_periods"]) for wn in pd}
    add("PD: 'in all cases a dc component of the tracking error' (gravity neglected)",
        "; ".join(f"wn={wn}: |dc| {np.round(dc[wn], 5).tolist()} rad, ac std {np.round(ac[wn], 5).tolist()}"
                  for wn in pd),
        "|mean error| over the last two periods > 0.2 x its standard deviation, both joints, every wn",
        yes(all(np.all(dc[wn] > 0.2 * ac[wn]) for wn in pd)))
    err = {wn: np.max(pd[wn]["rms_error_after_2s"]) for wn in pd}
    add("PD wn=10 'very bad', higher gains 'much better', 'even higher gains' better still",
        "; ".join(f"wn={wn}: RMS after 2 s {err[wn]:.4f} rad" for wn in pd),
        "RMS error after 2 s at least halves from wn = 10 to 25 and falls again to 50",
        yes(err[10] > 2 * err[25] and err[25] > err[50]))
    pid_dc = np.abs(np.asarray(S["PID"]["dc_error_per_period"]))
    ref = np.abs(np.asarray(S["PD wn=50"]["dc_error_last_2_periods"]))
    k_small = next((k + 1 for k in range(len(pid_dc)) if np.all(pid_dc[k] < 0.1 * ref)), None)
    add("PID (ki = 1000): dc error goes to zero 'after several iterations of the sinusoidal motion'",
        f"|dc| per 2 s period, joint 1: {np.round(pid_dc[:, 0], 5).tolist()}; below 10 % of PD wn=50's "
        f"({ref[0]:.5f}) from period {k_small}",
        "the per-period mean error falls below 10 % of PD's only after two or more periods, and keeps falling",
        yes(k_small is not None and k_small >= 2 and pid_dc[-1, 0] < 0.1 * pid_dc[0, 0]))
    a, b = np.max(S["PID"]["rms_error_after_2s"]), np.max(S["PD-gravity wn=50"]["rms_error_after_2s"])
    add("PID 'not as good as the PD-gravity controller ... for the same PD gains'",
        f"RMS after 2 s: PID {a:.2e} rad, PD-gravity wn=50 {b:.2e} rad", "PID's RMS after 2 s is larger", yes(a > b))
    peak = S["PID"]["max_torque"]
    j1 = abs(peak[0] - 78) < 0.15 * 78
    add("PID torque: 'frantic action near time zero, where the maximum positive excursion is 78 N-m'",
        f"max commanded torque per joint {np.round(peak, 1).tolist()} N m",
        "the largest positive torque within 15 % of 78 N m (joint 1 alone: 'partly')",
        "agrees" if abs(max(peak) - 78) < 0.15 * 78 else ("partly: joint 1 only" if j1 else "disagrees"))
    sat, free = S["PID +-35"], S["PID"]
    rs, rf = np.max(sat["rms_error_after_2s"]), np.max(free["rms_error_after_2s"])
    ms, mf = np.max(sat["max_abs_error"]), np.max(free["max_abs_error"])
    add("PID with +-35 N m limits: 'terrible'",
        f"RMS after 2 s {rs:.4f} rad with limits vs {rf:.5f} without; max |e| {ms:.3f} vs {mf:.3f} rad",
        "RMS after 2 s at least 10x worse than without limits ('partly': 2x to 10x)",
        "agrees" if rs > 10 * rf else ("partly" if rs > 2 * rf else "disagrees"))
    pdsat = S["PD wn=50 +-35"]
    rp, mp = np.max(pdsat["rms_error_after_2s"]), np.max(pdsat["max_abs_error"])
    add("PD with the same limits: 'not as bad' as saturated PID",
        f"PD wn=50 +-35: RMS after 2 s {rp:.4f} rad, max |e| {mp:.3f} rad; PID +-35: {rs:.4f} rad, {ms:.3f} rad",
        "saturated PD has the smaller max |e| and an RMS after 2 s no worse than 1.1x saturated PID's",
        yes(mp < ms and rp <= 1.1 * rs))
    ct = S["computed torque wn=10"]
    add("Exact computed torque (Example 3.4-1, 1 ms): 'tracking error exactly zero after 0.6 s'",
        f"max |e| after 0.6 s {ct['max_error_after_0.6s']:.2e} rad (the zero-order hold's jerk dt / (2 kp))",
        "max |e| after 0.6 s below 1 % of the 0.1 rad initial error (zero at the figure's scale; "
        "exactly zero is not possible with the input held over each step)",
        yes(ct["max_error_after_0.6s"] < 1e-3))
    return rows


def figures(traces, out):
    def errplot(keys, title, name, torque=False):
        fig, axes = plt.subplots(1, len(keys), figsize=(4.3 * len(keys), 3.4), squeeze=False)
        for ax, k in zip(axes[0], keys):
            tr = traces[k]
            y = np.asarray(tr.u_applied if torque else tr.e)
            for j in range(2):
                ax.plot(np.asarray(tr.t), y[:, j], label=f"{'tau' if torque else 'e'}{j + 1}")
            ax.set_title(k, fontsize=9)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("torque (N m)" if torque else "tracking error (rad)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        return save_figure(fig, out, name)

    pd = [f"PD wn={w}" for w in (10, 25, 50)]
    files = [
        errplot(pd, "Fig 3.4-13: PD classical joint control, tracking errors", "fig_3_4_13_pd_errors.png"),
        errplot(pd, "Fig 3.4-14: PD classical joint control, torques", "fig_3_4_14_pd_torques.png", True),
        errplot(["PID"], "Fig 3.4-15: PID, kv=100, kp=2500, ki=1000", "fig_3_4_15_pid_error.png"),
        errplot(["PID +-35"], "Fig 3.4-16: PID with +-35 N m limits, error", "fig_3_4_16_pid_sat_error.png"),
        errplot(["PID +-35"], "Fig 3.4-17: PID with +-35 N m limits, torque", "fig_3_4_17_pid_sat_torque.png", True),
        errplot(["PID +-35 clamping", "PID +-35 back-calculation", "PID +-35 observer a=0.9", "PD wn=50 +-35"],
                "Saturated PID with anti-windup, and saturated PD", "antiwindup_errors.png"),
        errplot(["PD wn=50", "PID", "PD-gravity wn=50", "computed torque wn=10"],
                "Comparison (same PD gains wn = 50 where it applies)", "comparison_errors.png"),
    ]
    return files


def main(argv=None) -> int:
    args = parser("example_3_4_4", __doc__).parse_args(argv)
    duration = 4.0 if args.quick else 10.0
    results = {}
    for label, on_traj in (("book_x0", False), ("on_trajectory", True)):
        traces = {k: ja.rollout(sim, g) for k, (sim, g) in cases(on_traj, duration).items()}
        S = {k: stats(tr, duration) for k, tr in traces.items()}
        results[label] = {"x0": "on the trajectory" if on_traj else list(ja.BOOK_X0), "cases": S, "claims": claims(S)}
        if not on_traj:
            results[label]["figures"] = figures(traces, args.out)
    lines = ["| statement of the text | criterion | simulated, x0 = (0.1, 0, 0, 0) | verdict | "
             "simulated, started on the trajectory | verdict |", "| --- | --- | --- | --- | --- | --- |"]
    cell = lambda x: str(x).replace("|", "\\|")
    for a, b in zip(results["book_x0"]["claims"], results["on_trajectory"]["claims"]):
        lines.append("| " + " | ".join(cell(x) for x in (a["claim"], a["criterion"], a["simulated"], a["verdict"],
                                                         b["simulated"], b["verdict"])) + " |")
    save_json(args.out, "results.json", results)
    return report(args.out, "claims.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
