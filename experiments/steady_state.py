"""PD set-point error against the bound e_ss < r g_b / kp (3.4-57), over a range of kp.

The arm holds a set point q_d under PD control (gravity not compensated);
the measured steady-state error is compared with the bound and with the exact
gravity balance kp e = G(q_d - e).  Joint 1's bound is tight when the arm is
stretched horizontally (q_d = 0), so two poses are shown.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

import jaxarm as ja
from experiments._common import parser, report, plt, save_figure, save_json

POSES = {"horizontal (0, 0)": (0.0, 0.0), "(0.4, 0.6)": (0.4, 0.6)}


def run(kps, duration):
    arm = ja.TwoLinkArm()
    gb = np.asarray(arm.gravity_bound())
    out = {}
    for name, pose in POSES.items():
        target = jnp.asarray(pose)
        sim = ja.Simulation(ja.classical_pd, trajectory=ja.SetPoint(target, target),
                            x0=jnp.concatenate([target, jnp.zeros(2)]), duration=duration)
        s = ja.evaluate_batch(sim, ja.Gains(kp=jnp.asarray(kps), kv=2 * jnp.sqrt(jnp.asarray(kps))))
        e = np.abs(np.asarray(s.final_error))
        # exact balance kp e = G(q_d - e), by fixed-point iteration in float64
        exact = []
        for kp in kps:
            x = np.zeros(2)
            for _ in range(200):
                x = np.asarray(arm.gravity(jnp.asarray(np.asarray(pose) - x))) / kp
            exact.append(np.abs(x))
        out[name] = {"kp": list(map(float, kps)), "e_ss": e.tolist(), "exact": np.asarray(exact).tolist(),
                     "bound": (gb[None, :] / np.asarray(kps)[:, None]).tolist(),
                     "within_bound": bool(np.all(e < gb / np.asarray(kps)[:, None]))}
    return out


def main(argv=None) -> int:
    args = parser("steady_state", __doc__).parse_args(argv)
    kps = np.logspace(1.5, 4, 8 if args.quick else 40)
    res = run(kps, 3.0 if args.quick else 10.0)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, (name, r) in zip(axes, res.items()):
        kp = np.asarray(r["kp"])
        for j in range(2):
            ax.loglog(kp, np.asarray(r["bound"])[:, j], f"C{j}--", label=f"bound g_b/kp, joint {j + 1}")
            ax.loglog(kp, np.asarray(r["e_ss"])[:, j], f"C{j}o", ms=4, label=f"simulated, joint {j + 1}")
            ax.loglog(kp, np.asarray(r["exact"])[:, j], f"C{j}-", lw=0.8, label=f"kp e = G(q_d - e), joint {j + 1}")
        ax.set_title(f"PD set point at q_d = {name}", fontsize=10)
        ax.set_xlabel("kp")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("|e_ss| (rad)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, args.out, "steady_state_error.png")
    save_json(args.out, "results.json", res)
    lines = ["| pose | within bound (3.4-57) at every kp | max relative difference, simulated vs exact balance |", "| --- | --- | --- |"]
    for name, r in res.items():
        rel = np.max(np.abs(np.asarray(r["e_ss"]) - np.asarray(r["exact"])) / np.maximum(np.asarray(r["exact"]), 1e-12))
        lines.append(f"| {name} | {r['within_bound']} | {rel:.2e} |")
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
