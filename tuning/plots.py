"""Report figures for a tuning run (PNG, matplotlib's Agg backend)."""

from __future__ import annotations

import os
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tuning import io  # noqa: E402


def _save(fig, path):
    try:
        io.write_figure(fig, path)
    finally:
        plt.close(fig)


def best_so_far(history: dict):
    """The best hard-limit cost after each judgement as the tuner ranks results (a result that meets the
    constraints before any that does not, then the lowest cost), and whether it meets them.  The points the
    restoration brought back to a constraint's boundary (``history["restored"]``: iteration, cost; they meet
    the constraints) count at the judgement of their iteration."""
    ev = np.asarray(history["eval_cost"], float)
    ok = np.asarray(history.get("eval_feasible", np.ones_like(ev, bool)), bool)
    met = np.where(ok, ev, np.inf).min(axis=1)
    at = {int(i): k for k, i in enumerate(history.get("eval_iteration", range(len(ev))))}
    for it, c in history.get("restored", []):
        if int(it) in at:
            met[at[int(it)]] = min(met[at[int(it)]], float(c))
    met = np.minimum.accumulate(met)
    return np.where(np.isfinite(met), met, np.minimum.accumulate(ev.min(axis=1))), np.isfinite(met)


def cost_history(result: dict, path: str) -> None:
    h = result["history"]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    train = np.asarray(h["train_cost"])
    if train.size:
        ax.semilogy(h["iteration"], train, color="0.8", lw=0.8)
        ax.semilogy(h["iteration"], train.min(axis=1), color="C0", label="training model, best start")
    best, met = best_so_far(h)
    ax.semilogy(h["eval_iteration"], best, "o-", color="C3", label="hard-limit model, best so far")
    if not np.all(met):  # before any start met the constraints: the best that did not, hollow
        ax.semilogy(np.asarray(h["eval_iteration"])[~met], best[~met], "o", color="C3", mfc="white",
                    label="(constraints not met yet)")
    p = h.get("polish")
    polished = bool(p and p["best_cost"])
    if polished:  # the polishing generations, spread over one step after the last
        last = h["eval_iteration"][-1]
        x = last + np.arange(1, len(p["best_cost"]) + 1) / len(p["best_cost"])
        ax.semilogy(np.concatenate([[last], x]), np.minimum.accumulate(np.concatenate([best[-1:], p["best_cost"]])),
                    ".-", color="C2", label=f"polish (local CMA-ES, {p['evaluations'][-1] - p['from']} evaluations)")
    ax.set_xlabel("iteration (polish: one step after the last)" if polished else "iteration")
    ax.set_ylabel(f"cost ({result['config']['cost']})")
    ax.set_title("Gain tuning: cost history (grey: every start)")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()  # else the y label is cut at the left edge
    _save(fig, path)


def _label(gains, schedule=None):
    def fmt(v):
        return "(" + ", ".join(f"{x:.4g}" for x in np.ravel(v)) + ")" if np.ndim(v) else f"{v:.4g}"

    span = (schedule or {}).get("gain_range_over_motion")
    if span:  # a gain schedule: its base gains are its gains nowhere in particular; the range over the motion
        return "scheduled, over the motion:\n" + "\n".join(
            f"{k} {fmt(v['min'])}..{fmt(v['max'])}" for k, v in span.items())
    if np.size(gains["kp"]) > 2:  # many joints: one line per gain
        return f"kp={fmt(gains['kp'])}\nkv={fmt(gains['kv'])}\nki={fmt(gains['ki'])}"
    return f"kp={fmt(gains['kp'])}\nkv={fmt(gains['kv'])}, ki={fmt(gains['ki'])}"


ZOOM_S = 0.05  # length of the zoomed torque window


def tracking(result: dict, traces, path: str) -> None:
    """Tracking errors and torques before and after, in the manner of Figs 3.4-13 ... 3.4-17.

    The bottom row zooms into 50 ms of the applied torque, sample by sample,
    where chatter at the loop's Nyquist rate (a torque flipping every sample)
    is visible; its title gives the torque variation and chatter share.
    """
    n = np.asarray(traces[0].e).shape[1]
    fig, axes = plt.subplots(3, 2, figsize=(11, 9) if n <= 2 else (13, 10), gridspec_kw={"height_ratios": [1, 1, 0.8]})
    u_max = np.broadcast_to(np.asarray(result["config"]["u_max"], float), (n,))
    # one pair of limit lines when every joint has the same finite limit; otherwise the title lists them
    limit_lines = (u_max[0],) if np.all(u_max == u_max[0]) and np.isfinite(u_max[0]) else ()
    limits = f"+-{u_max[0]:g}" if np.all(u_max == u_max[0]) else "+-[" + ", ".join(f"{x:g}" for x in u_max) + "]"
    for col, (tr, key) in enumerate(zip(traces, ("initial", "tuned"))):
        t = np.asarray(tr.t)
        ax = axes[0, col]
        for j in range(n):
            ax.plot(t, np.asarray(tr.e)[:, j], label=f"e{j + 1}")
        ax.set_ylabel("tracking error (rad)")
        ax.set_title(f"{key}: {_label(result[key]['gains'], result[key].get('schedule'))}", fontsize=9 if n <= 2 else 7)
        ax.legend(loc="upper right", fontsize=None if n <= 2 else 6, ncol=1 if n <= 2 else 3)
        ax.grid(alpha=0.3)
        ax.sharex(axes[1, col])
        ax = axes[1, col]
        for j in range(n):
            ax.plot(t, np.asarray(tr.u_applied)[:, j], color=f"C{j}", label=f"tau{j + 1} applied")
            ax.plot(t, np.asarray(tr.u_cmd)[:, j], color=f"C{j}", ls=":", lw=0.8, label=f"tau{j + 1} commanded")
        for lim in limit_lines:
            for s in (1, -1):
                ax.axhline(s * lim, color="k", lw=0.6, ls="--")
        lim = 1.5 * max(float(np.max(np.abs(np.asarray(tr.u_applied)))), 1e-9)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("torque (N m)")
        ax.legend(loc="upper right", fontsize=7 if n <= 2 else 5, ncol=2 if n <= 2 else 4)
        ax.grid(alpha=0.3)
        ax = axes[2, col]
        t0 = 0.5 * float(t[-1])
        w = (t >= t0) & (t < t0 + ZOOM_S)
        for j in range(n):
            ax.step(t[w], np.asarray(tr.u_applied)[w, j], where="post", color=f"C{j}", lw=0.9, marker=".", ms=3,
                    label=f"tau{j + 1} applied")
        for lim in limit_lines:
            for s in (1, -1):
                ax.axhline(s * lim, color="k", lw=0.6, ls="--")
        r = result[key]
        tv = ", ".join(f"{v:.0f}" for v in r["torque_variation"])
        ch = ", ".join(f"{100 * v:.1f}%" for v in r["chatter"])
        sep = " " if n <= 2 else "\n"  # many joints: the chatter shares on a line of their own
        ax.set_title(f"zoom {1e3 * ZOOM_S:.0f} ms: torque variation [{tv}] N m/s,{sep}chatter [{ch}]",
                     fontsize=8 if n <= 2 else 7)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("torque (N m)")
        ax.legend(loc="upper right", fontsize=7 if n <= 2 else 5, ncol=1 if n <= 2 else 3)
        ax.grid(alpha=0.3)
    arm = str(result["config"].get("arm", "two_link"))
    arm = os.path.basename(arm) if arm.lower().endswith(".urdf") else arm  # a URDF by its file name, not its path
    title = (f"{arm}, {result['config']['law']}, anti-windup {result['config']['antiwindup']}, limits {limits} N m, "
             f"T = {1e3 * result['config']['control_period']:g} ms: before and after tuning")
    fig.suptitle("\n".join(textwrap.wrap(title, 110)), fontsize=10)  # long titles wrap instead of running off
    fig.tight_layout()
    _save(fig, path)


def scenarios(result: dict, path: str) -> None:
    """Cost and applied-torque variation in every scenario of the set, initial against tuned gains."""
    names = [s["name"] for s in result["initial"]["scenarios"]]
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, label in ((axes[0], "cost", "cost (log scale)"), (axes[1], "torque_variation", "torque variation (N m/s)")):
        for k, (which, color) in enumerate((("initial", "0.6"), ("tuned", "C0"))):
            vals = [s[key] if key == "cost" else sum(s[key]) for s in result[which]["scenarios"]]
            bars = ax.bar(x + (k - 0.5) * 0.38, vals, width=0.38, color=color, label=which)
            for b, s in zip(bars, result[which]["scenarios"]):
                if s["diverged"]:
                    ax.annotate("diverged", (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", fontsize=7)
        ax.set_xticks(x, names, rotation=15, fontsize=8)
        ax.set_ylabel(label)
        if key == "cost":
            ax.set_yscale("log")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
    c = result["constraints"]
    fig.suptitle(f"Scenarios ({result['aggregate']}): constraints "
                 f"{'met' if c['met'] else 'NOT met'} by the tuned gains", fontsize=10)
    fig.tight_layout()
    _save(fig, path)
