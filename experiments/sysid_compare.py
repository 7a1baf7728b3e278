"""jaxarm's identification against MuJoCo's own ``mujoco.sysid`` on the same MuJoCo logs of a 6-joint arm.

The robot (:mod:`experiments.arm_logs`): the bundled PUMA 560, made physical, with every link changed,
viscous friction, armature and Coulomb friction (MuJoCo's ``frictionloss``) it does not declare, a
payload on the last link in one of the two logs, a logger one sample late with 1e-5 rad of noise.
Both tools get the same two logs, the same nominal arm and the same parameters to find: every link's
ten inertial parameters, the payload's ten, damping, armature and frictionloss per joint, and the delay.

``mujoco.sysid`` (the ``mujoco[sysid]`` extra) is set up as its documentation and tests show: an MjSpec
of the nominal arm with motor actuators and joint-position sensors (and one with the payload body), a
``ParameterDict`` of ``body_inertia_param(..., InertiaType.Pseudo)`` per body (log-Cholesky, physical
by construction) and joint parameters with box bounds, ``ModelSequences`` of the measured rollouts,
``build_residual_fn``, ``optimize(optimizer="mujoco")`` (its Levenberg-Marquardt with finite-difference
Jacobians, rollouts on every core) and ``calculate_intervals``; the delay a parameter (seconds) that a
``modify_residual`` applies with ``apply_resample_and_delay``.  It rolls each sequence out open loop from
a given state and fits no states, so the logs are cut into windows of ``--window`` s, each starting at
the measured position with the velocity of an 11-sample central difference.

Compared: wall time; the errors against the truth of the combinations the data determine (jaxarm's,
in its standard errors, both tools' estimates evaluated on them), of the payload's mass and of the
joint parameters; each tool's stated uncertainty; and a held-out log with the payload, predicted by each
identified model (segment starts fitted, the model fixed).
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from experiments import arm_logs
from experiments._common import parser, report, save_json

T, DELAY, NOISE = 1e-3, 1, 1e-5
PAYLOAD_MASS, COULOMB = 1.4, 0.5


def _spec(arm, names, payload=None):
    import mujoco

    from jaxarm.plants import to_mjcf

    extra = ("<actuator>" + "".join(f'<motor name="{j}" joint="{j}"/>' for j in names) + "</actuator><sensor>"
             + "".join(f'<jointpos name="{j}_pos" joint="{j}"/>' for j in names) + "</sensor>")
    return mujoco.MjSpec.from_string(to_mjcf(arm, timestep=T, payload=payload, actuators=extra))


def _set(joint, attr, value):
    """A joint attribute of an MjSpec: a number, or (damping) the first of its coefficients, the linear one."""
    current = getattr(joint, attr)
    if np.ndim(current):
        current[0] = value
    else:
        setattr(joint, attr, value)


def _windows(sysid, model, q, tau, window):
    """(initial states, controls, sensor series) of a log cut into windows of ``window`` s."""
    L, half = int(round(window / T)), 5
    states, controls, sensors = [], [], []
    for s in range(half, len(q) - L - half, L):
        v = (q[s + half] - q[s - half]) / (2 * half * T)
        states.append(sysid.create_initial_state(model, q[s], v))
        t = np.arange(L) * T
        controls.append(sysid.TimeSeries(t, tau[s:s + L]))
        sensors.append(sysid.TimeSeries.from_names(t, q[s:s + L], model))
    return states, controls, sensors


def _sysid(logs, nominal, names, window, iterations):
    """mujoco.sysid's fit: (estimates as jaxarm's linear parameters, delay in samples, stated half-widths of the
    payload mass's 95 % interval, seconds, iterations' objective)."""
    from mujoco import sysid

    n = nominal.n_joints
    pl_nom = {"mass": float(nominal.mass[-1]), "com": [0.0, 0.0, 0.0],
              "inertia": np.eye(3) * 1e-2 * float(nominal.mass[-1]) * 1e-2}
    specs = {False: _spec(nominal, names), True: _spec(nominal, names, pl_nom)}
    model = specs[True].compile()
    params = sysid.ParameterDict()
    for i in range(n):
        params.add(sysid.body_inertia_param(specs[True], model, f"link{i + 1}", sysid.InertiaType.Pseudo))
    payload = sysid.body_inertia_param(specs[True], model, "payload", sysid.InertiaType.Pseudo,
                                       mass_bound_mult=np.array([0.01, 100.0]))
    inner = payload.modifier
    payload.modifier = lambda spec, p: inner(spec, p) if spec.body("payload") is not None else None
    params.add(payload)
    vec = lambda v: np.broadcast_to(np.asarray(0.0 if v is None else v, float), (n,))  # noqa: E731
    for key, attr, hi in (("fv", "damping", 5.0), ("armature", "armature", 2.0), ("fc", "frictionloss", 3.0)):
        for j, nom in zip(names, vec(getattr(nominal, key))):
            params.add(sysid.Parameter(f"{j}.{key}", nom, 0.0, max(hi, 2 * nom),
                                       modifier=lambda s, p, j=j, a=attr: _set(s.joint(j), a, float(p.value[0]))))
    params.add(sysid.Parameter("delay", 0.0, 0.0, 3 * T))
    params.move_off_bounds()
    sequences = []
    for carried, (q, tau) in logs.items():
        m = specs[carried].compile()
        st, ct, se = _windows(sysid, m, q, tau, window)
        sequences.append(sysid.ModelSequences(f"log{int(carried)}", specs[carried], [f"w{k}" for k in range(len(st))],
                                              st, ct, se))

    def delayed(prm, predicted, measured, model, return_pred_all, state=None, **_):
        pred = sysid.apply_resample_and_delay(predicted, measured.times, float(prm["delay"].value[0]))
        res = sysid.normalize_residual(sysid.weighted_diff(predicted_data=pred.data, measured_data=measured.data,
                                                           model=model), measured.data)
        return res, pred, measured

    residual_fn = sysid.build_residual_fn(models_sequences=sequences, modify_residual=delayed)
    start = time.perf_counter()
    opt, result = sysid.optimize(initial_params=params, residual_fn=residual_fn, optimizer="mujoco",
                                 max_iters=iterations, verbose=False)
    seconds = time.perf_counter() - start
    residuals, _, _ = residual_fn(opt.as_vector(), opt)
    _, half = sysid.calculate_intervals(residuals, result.jac)
    spec = specs[True]
    sysid.apply_param_modifiers(opt, spec)
    est = {}
    for i in range(n):
        pi = sysid.model_modifier.pi_from_body(spec, f"link{i + 1}")  # m, m c, I about the body origin (3, 3)
        I = pi[4:].reshape(3, 3)
        est.update({f"link{i + 1}.{k}": float(v) for k, v in zip(
            ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz"),
            [pi[0], *pi[1:4], I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]])})
    pi = sysid.model_modifier.pi_from_body(spec, "payload")
    m, c = float(pi[0]), pi[1:4] / pi[0]
    I_c = pi[4:].reshape(3, 3) - m * (c @ c * np.eye(3) - np.outer(c, c))
    for key in ("fv", "armature", "fc"):
        est.update({f"{j}.{key}": float(opt[f"{j}.{key}"].value[0]) for j in names})
    mass_half = float(2 * m * half[10 * n])  # the payload's first coordinate is alpha, its mass exp(2 alpha)
    return {"estimate": est, "payload": {"mass": m, "com": c.tolist(), "inertia": I_c.tolist(),
                                        "mass_half_width_95": mass_half},
            "delay_s": float(opt["delay"].value[0]),
            "seconds": seconds, "intervals_finite": int(np.sum(np.isfinite(half))), "intervals": len(half)}


def main(argv=None) -> int:
    p = parser("sysid_compare", __doc__)
    p.add_argument("--duration", type=float, default=4.0, help="each log's length, s")
    p.add_argument("--window", type=float, default=0.25, help="mujoco.sysid's window (and jaxarm's segment), s")
    p.add_argument("--iterations", type=int, default=30, help="mujoco.sysid's iteration limit")
    args = p.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxarm import models
    from jaxarm.identify import Log, identify
    from jaxarm.identify.model import physical
    from jaxarm.plants import add_payload, joint_names

    from experiments.worked_arm import _prediction

    if args.quick:
        args.duration, args.iterations = 2.0, 2
    out = args.out
    os.makedirs(out, exist_ok=True)
    name = "puma560"
    bundled = models.bundled(name, quiet=True)
    truth = arm_logs.true_arm(bundled, seed=0, payload_mass=PAYLOAD_MASS, coulomb=COULOMB)
    nominal = dataclasses.replace(physical(bundled)[0], fc_model="stiction")
    names, n = joint_names(nominal), nominal.n_joints
    q_d, qd_d = arm_logs.reference(n, arm_logs.HOME[name], args.duration, T, seed=0)
    rng = np.random.default_rng(0)
    logs = {}
    for carried in (False, True):
        q, tau = arm_logs.run(truth, q_d, qd_d, T, carried=carried)
        logs[carried] = (arm_logs.measured(q, DELAY, NOISE, 0.0, rng), tau)
    hq, hqd = arm_logs.reference(n, arm_logs.HOME[name], 1.0, T, seed=7, amplitude=0.3)
    q, tau = arm_logs.run(truth, hq, hqd, T, carried=True)
    held = arm_logs.write_csv(os.path.join(out, "held_out_log.csv"), T, arm_logs.measured(q, DELAY, NOISE, 0.0, rng),
                              tau, names)
    true = arm_logs.true_linear(truth.arm, truth.payload)
    # jaxarm
    as_log = lambda k: Log(name, np.arange(len(logs[k][0])) * T, logs[k][0], None, logs[k][1], names, "applied")  # noqa: E731
    print(f"jaxarm: two {args.duration:g} s logs", flush=True)
    start = time.perf_counter()
    fit = identify([as_log(False)], nominal, payload_logs=[as_log(True)], delays=(0, 1, 2), sigma_q=NOISE,
                   segment=args.window)
    jax_seconds = time.perf_counter() - start
    jest = dict(zip(fit.names, fit.estimate.tolist()))
    print(f"jaxarm: {jax_seconds:.1f} s, delay {fit.delay}, residual {fit.rms.max():.3g} rad; mujoco.sysid", flush=True)
    s = _sysid(logs, nominal, names, args.window, args.iterations)
    sest = dict(s["estimate"])
    sest.update(arm_logs.payload_linear(nominal, s["payload"]["mass"], s["payload"]["com"], s["payload"]["inertia"]))

    def zs(est):
        return np.array([abs(sum(v * (est[k] - true[k]) for k, v in cb["terms"].items())) / cb["stderr"]
                         for cb in fit.combinations])

    z_j, z_s = zs(jest), zs(sest)
    joint_keys = [f"{j}.{k}" for k in ("fv", "fc", "armature") for j in names]
    rel = lambda est: {k: abs(est[k] - true[k]) / abs(true[k]) for k in joint_keys}  # noqa: E731

    def arm_of(est):
        from jaxarm.identify.model import Spec, arm_of as theta_arm, layout

        lay = layout(nominal, Spec(payload=True), "linear")
        pi = np.array([est[k] for k in lay.names])
        return theta_arm(jax.numpy.asarray(pi), nominal, lay, nonnegative=True, payload=1.0)

    s_delay = int(round(s["delay_s"] / T))
    held_rms = {"jaxarm": _prediction(fit.loaded, held, names, fit.delay),
                "mujoco.sysid": _prediction(arm_of(sest), held, names, s_delay),
                "nominal": _prediction(add_payload(nominal, float(nominal.mass[-1])), held, names, DELAY)}
    res = {"arm": name, "logs_s": [args.duration, args.duration], "window_s": args.window,
           "truth": {"payload_mass": PAYLOAD_MASS, "delay_samples": DELAY},
           "jaxarm": {"seconds": jax_seconds, "delay_samples": fit.delay, "payload_mass": fit.payload["mass"],
                      "payload_mass_stderr": fit.payload["mass_stderr"], "residual_rms_rad": fit.rms.tolist(),
                      "combinations_within_3": [int(np.sum(z_j < 3)), len(z_j)],
                      "combination_error_median_stderr": float(np.median(z_j)),
                      "joint_relative_error_median": float(np.median(list(rel(jest).values())))},
           "mujoco.sysid": {"seconds": s["seconds"], "iterations_limit": args.iterations, "delay_s": s["delay_s"],
                            "payload": s["payload"], "intervals_finite": [s["intervals_finite"], s["intervals"]],
                            "combinations_within_3": [int(np.sum(z_s < 3)), len(z_s)],
                            "combination_error_median_stderr": float(np.median(z_s)),
                            "joint_relative_error_median": float(np.median(list(rel(sest).values())))},
           "held_out_rms_rad": held_rms}
    save_json(out, "results.json", res)
    J, S = res["jaxarm"], res["mujoco.sysid"]
    lines = [f"PUMA 560, two {args.duration:g} s MuJoCo logs at 1 kHz (one with a {PAYLOAD_MASS} kg payload), "
             f"frictionloss, a {DELAY}-sample delay, {NOISE:g} rad of noise", "",
             "| | jaxarm | mujoco.sysid |", "| --- | --- | --- |",
             f"| wall time (s) | {J['seconds']:.1f} | {S['seconds']:.1f} (limit {args.iterations} iterations) |",
             f"| delay found | {J['delay_samples']} samples | {S['delay_s'] * 1e3:.3f} ms |",
             f"| payload mass (true {PAYLOAD_MASS} kg) | {J['payload_mass']:.5g} +- {J['payload_mass_stderr']:.2g} | "
             f"{S['payload']['mass']:.5g} +- {S['payload']['mass_half_width_95'] / 1.96:.2g} |",
             f"| combinations within 3 jaxarm standard errors | {J['combinations_within_3'][0]} of "
             f"{J['combinations_within_3'][1]} | {S['combinations_within_3'][0]} of {S['combinations_within_3'][1]} |",
             f"| median combination error (jaxarm standard errors) | {J['combination_error_median_stderr']:.3g} | "
             f"{S['combination_error_median_stderr']:.3g} |",
             f"| median relative error, friction and armature | {J['joint_relative_error_median']:.2%} | "
             f"{S['joint_relative_error_median']:.2%} |",
             f"| finite intervals | every identifiable parameter | {S['intervals_finite'][0]} of "
             f"{S['intervals_finite'][1]} |",
             f"| held-out prediction, RMS max over joints (rad) | {max(held_rms['jaxarm']):.3g} | "
             f"{max(held_rms['mujoco.sysid']):.3g} (nominal model: {max(held_rms['nominal']):.3g}) |"]
    return report(out, "table.md", lines)


if __name__ == "__main__":
    raise SystemExit(main())
