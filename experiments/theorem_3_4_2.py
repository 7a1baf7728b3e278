"""Theorem 3.4-2: with PD control and e(0) = 0, e'(0) = 0 the tracking errors stay in a ball
whose radius decreases approximately as 1/sqrt(kv) for large kv.

Classical PD on the book's arm and trajectory, started on the trajectory,
kv swept over two decades for three ways of choosing kp with kv (kp fixed,
kp proportional to kv, critical damping kp = kv^2/4).  The radius is the
largest |(e, e')| over 10 s; the slope of log radius against log kv is
fitted over the upper half of the range.  RK4 runs at dt = 0.2 ms so that the
largest kv (stiff joint damping) is still integrated stably.
"""

from __future__ import annotations

import numpy as np
import jax
import jax.numpy as jnp

import jaxarm as ja
from experiments._common import parser, report, plt, save_figure, save_json

FAMILIES = {"kp = 100 (fixed)": lambda kv: 100.0 + 0 * kv,
            "kp = 10 kv": lambda kv: 10.0 * kv,
            "kp = kv^2 / 4 (critical)": lambda kv: kv**2 / 4}


def radius(sim, kp, kv):
    def one(kp, kv):
        tr = ja.rollout(sim, ja.Gains(kp, kv))
        return jnp.max(jnp.sqrt(jnp.sum(tr.e**2, 1) + jnp.sum((tr.qdot_d - tr.qdot) ** 2, 1)))

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(kp), jnp.asarray(kv)))


def main(argv=None) -> int:
    args = parser("theorem_3_4_2", __doc__).parse_args(argv)
    kv = np.logspace(1, 3, 6 if args.quick else 21)
    sim = ja.Simulation(ja.classical_pd, x0=None, dt=2e-4, duration=2.0 if args.quick else 10.0)
    res = {}
    for name, fam in FAMILIES.items():
        r = radius(sim, fam(kv), kv)
        upper = kv >= np.sqrt(kv[0] * kv[-1])
        slope, icpt = np.polyfit(np.log(kv[upper]), np.log(r[upper]), 1)
        local = np.diff(np.log(r)) / np.diff(np.log(kv))
        res[name] = {"kv": kv.tolist(), "kp": np.asarray(fam(kv)).tolist(), "radius": r.tolist(),
                     "fitted_slope_upper_half": float(slope), "intercept": float(icpt),
                     "local_slopes": local.tolist()}
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for i, (name, r) in enumerate(res.items()):
        ax.loglog(r["kv"], r["radius"], "o-", ms=3, color=f"C{i}",
                  label=f"{name}: slope {r['fitted_slope_upper_half']:.2f}")
    ref = np.asarray(res["kp = 10 kv"]["radius"])[0] * np.sqrt(kv[0] / kv)
    ax.loglog(kv, ref, "k--", lw=0.8, label="1/sqrt(kv) for reference")
    ax.set_xlabel("kv")
    ax.set_ylabel("max |(e, e')| over 10 s")
    ax.set_title("Theorem 3.4-2: PD tracking-error radius against kv", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, args.out, "theorem_3_4_2.png")
    save_json(args.out, "results.json", res)
    lines = ["| kp family | fitted slope, upper half of kv | local slope range |", "| --- | ---: | --- |"]
    for name, r in res.items():
        lines.append(f"| {name} | {r['fitted_slope_upper_half']:.3f} | "
                     f"{min(r['local_slopes']):.2f} ... {max(r['local_slopes']):.2f} |")
    return report(args.out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
