"""Digital control (Section 3.5): computed torque against sample period, and digital PID windup.

1. Digital PD computed torque (Example 3.5-1) on the book's arm and
   trajectory, wn = 10, at T = 5, 20, 50, 100 ms (zero-order hold, RK4 at
   1 ms), started on the trajectory: tracking error against T, and whether the
   joint-2 torque settles into the trajectory's 2 s period or into a limit
   cycle of its own (the share of the torque's spectrum, over the last 6 s,
   away from the trajectory's harmonics).
2. Digital PID (bilinear, filtered derivative N = 10) at T = 2 ms with
   +-35 N m limits, on the book's tracking case (x0 = (0.1, 0, 0, 0)) and on a
   saturating set-point step, with the observer-polynomial anti-windup at
   alpha = 1 (none), 0.9, 0.5, 0.  (With the book's gains kp = 2500, kv = 100
   the digital PID is stable at T = 1 and 2 ms but not at 5 ms: the script
   records the unsaturated RMS error at each of those periods.)
"""

from __future__ import annotations

import numpy as np

import jaxarm as ja
from experiments._common import parser, report, plt, save_figure, save_json

PERIODS_MS = (5, 20, 50, 100)
ALPHAS = (1.0, 0.9, 0.5, 0.0)


def off_harmonic_share(t, y, base_period=2.0, window=6.0):
    """Fraction of the (mean-removed) spectral energy of y(t) over the last ``window`` s
    that lies away from multiples of 1/base_period."""
    m = t >= t[-1] - window + 1e-9
    yy = y[m] - np.mean(y[m])
    F = np.abs(np.fft.rfft(yy)) ** 2
    f = np.fft.rfftfreq(len(yy), t[1] - t[0])
    harmonic = np.abs(f * base_period - np.round(f * base_period)) < 0.5 * base_period / window
    return float(F[~harmonic].sum() / max(F.sum(), 1e-300))


def computed_torque_part(duration):
    out, traces = {}, {}
    for T in PERIODS_MS:
        sim = ja.Simulation(ja.pd_computed_torque, duration=duration, control_period=T / 1000)
        tr = ja.rollout(sim, ja.Gains.critical(10.0))
        t, e, u = np.asarray(tr.t), np.asarray(tr.e), np.asarray(tr.u_applied)
        out[f"{T} ms"] = {
            "rms_error": np.sqrt(np.mean(e**2, 0)).tolist(),
            "max_abs_error": np.max(np.abs(e), 0).tolist(),
            "torque2_off_harmonic_share": off_harmonic_share(t, u[:, 1]),
            "diverged": bool(tr.summary.diverged),
        }
        traces[T] = tr
    return out, traces


PID_PERIOD = 2e-3


def step_sim(law, duration):
    target = (1.0, 0.5)
    return ja.Simulation(law, trajectory=ja.SetPoint(target, (0.0, 0.0)), x0=np.zeros(4), duration=duration,
                         u_max=35.0, control_period=PID_PERIOD)


def pid_part(duration):
    out, traces = {}, {}
    g_track, g_step = ja.Gains(2500.0, 100.0, 1000.0), ja.Gains(400.0, 40.0, 1000.0)
    for a in ALPHAS:
        law = ja.digital_pid(alpha=a)
        tr_t = ja.rollout(ja.book_simulation(law, u_max=35.0, control_period=PID_PERIOD, duration=duration), g_track)
        tr_s = ja.rollout(step_sim(law, min(duration, 6.0)), g_step)
        q = np.asarray(tr_s.q)
        out[f"alpha={a:g}"] = {
            "tracking_rms_error_after_2s": np.sqrt(np.mean(np.asarray(tr_t.e)[np.asarray(tr_t.t) >= 2] ** 2, 0)).tolist(),
            "tracking_max_abs_error": np.max(np.abs(np.asarray(tr_t.e)), 0).tolist(),
            "step_overshoot": (np.max(q / np.array([1.0, 0.5]), 0) - 1).tolist(),
            "step_final_error": np.abs(np.asarray(tr_s.e)[-1]).tolist(),
        }
        traces[a] = (tr_t, tr_s)
    stability = {}
    for T in (1e-3, 2e-3, 5e-3):
        tr = ja.rollout(ja.book_simulation(ja.digital_pid(), control_period=T, duration=duration), g_track)
        late = np.asarray(tr.t) >= 2
        stability[f"{T * 1000:g} ms"] = np.sqrt(np.mean(np.asarray(tr.e)[late] ** 2, 0)).tolist()
    out["unsaturated_rms_error_after_2s_by_period"] = stability
    return out, traces


def main(argv=None) -> int:
    args = parser("digital_control", __doc__).parse_args(argv)
    duration = 4.0 if args.quick else 10.0
    ct, ct_tr = computed_torque_part(duration)
    pid, pid_tr = pid_part(duration)
    fig, axes = plt.subplots(2, len(PERIODS_MS), figsize=(4 * len(PERIODS_MS), 6), sharex=True)
    for i, T in enumerate(PERIODS_MS):
        tr = ct_tr[T]
        for j in range(2):
            axes[0, i].plot(tr.t, np.asarray(tr.e)[:, j], label=f"e{j + 1}")
            axes[1, i].plot(tr.t, np.asarray(tr.u_applied)[:, j], label=f"tau{j + 1}")
        axes[0, i].set_title(f"T = {T} ms", fontsize=10)
        axes[1, i].set_xlabel("time (s)")
        for ax in axes[:, i]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("tracking error (rad)")
    axes[1, 0].set_ylabel("torque (N m)")
    fig.suptitle("Digital computed torque, wn = 10, zero-order hold", fontsize=10)
    fig.tight_layout()
    save_figure(fig, args.out, "digital_computed_torque.png")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for a, (tr_t, tr_s) in pid_tr.items():
        axes[0].plot(tr_t.t, np.asarray(tr_t.e)[:, 0], label=f"alpha = {a:g}")
        axes[1].plot(tr_s.t, np.asarray(tr_s.q)[:, 0], label=f"alpha = {a:g}")
    axes[0].set_title("book tracking, +-35 N m: e1", fontsize=10)
    axes[1].set_title("set-point step to q1 = 1 rad, +-35 N m: q1", fontsize=10)
    for ax in axes:
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Digital PID (T = {PID_PERIOD * 1000:g} ms) with observer-polynomial anti-windup", fontsize=10)
    fig.tight_layout()
    save_figure(fig, args.out, "digital_pid_antiwindup.png")
    res = {"computed_torque": ct, "digital_pid": pid}
    save_json(args.out, "results.json", res)
    lines = ["| T | RMS error (rad) | max abs error (rad) | joint-2 torque energy off the 0.5 Hz harmonics |",
             "| --- | --- | --- | ---: |"]
    for k, v in ct.items():
        lines.append(f"| {k} | {np.round(v['rms_error'], 5).tolist()} | {np.round(v['max_abs_error'], 5).tolist()} | "
                     f"{v['torque2_off_harmonic_share']:.3f} |")
    lines += ["", f"| digital PID, T = {PID_PERIOD * 1000:g} ms, +-35 N m | tracking max abs error (rad) | tracking RMS after 2 s (rad) "
              "| step overshoot | step final abs error |", "| --- | --- | --- | --- | --- |"]
    for k, v in pid.items():
        if not k.startswith("alpha"):
            continue
        lines.append(f"| {k} | {np.round(v['tracking_max_abs_error'], 4).tolist()} | "
                     f"{np.round(v['tracking_rms_error_after_2s'], 5).tolist()} | "
                     f"{np.round(v['step_overshoot'], 3).tolist()} | {np.round(v['step_final_error'], 5).tolist()} |")
    lines += ["", "unsaturated digital PID, book gains, RMS error after 2 s by sample period: "
              + ", ".join(f"{k}: {np.round(v, 4).tolist()}" for k, v in pid["unsaturated_rms_error_after_2s_by_period"].items())]
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
