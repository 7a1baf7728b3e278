"""The worked example on a 6- or 7-joint arm (``python -m experiments.worked_example --arm puma560`` or ``panda``).

MuJoCo stands for the robot: the bundled arm (made physical where its table is not) with every
link's mass, centre and inertia changed, viscous friction, armature and Coulomb friction it does not
declare (MuJoCo's ``frictionloss``), a payload on the last link, and a logger that reads the joints
one sample late, quantised and noisy (:mod:`experiments.arm_logs`).  jaxarm is told the bundled
arm, which log carried the payload, and that the friction is dry (``--coulomb-model stiction``).
In one run:

1. ``python -m tuning.identify --design`` writes an excitation within the arm's limits;
2. MuJoCo runs it under a PD law (with its own bias forces), without and with the payload, and a
   held-out motion (sums of sines, with the payload);
3. ``python -m tuning.identify LOG --payload-log LOG --coulomb-model stiction`` fits the arm, the
   payload, the friction, the armature and the delay; the identified and the nominal model predict
   the held-out log;
4. ``python -m tuning.optimize --law mujoco_position`` tunes MuJoCo position actuators on the
   identified model carrying the identified payload;
5. ``python -m tuning.export --format mujoco`` writes them as MJCF actuators, which run on the MuJoCo
   arm with its payload and friction, next to what jaxarm predicted for them.
"""

from __future__ import annotations

import json
import os
import shutil
import xml.etree.ElementTree as ET

import numpy as np

from experiments import arm_logs
from experiments._common import report, save_json

DELAY, NOISE, T = 1, 1e-5, 1e-3
QUANTUM = 2 * np.pi / 2 ** 20  # a 20-bit encoder: 6.0e-6 rad
PAYLOAD_MASS = {"puma560": 1.4, "panda": 1.0}
COULOMB = 0.5  # N m, times U(0.5, 1.5) per joint


def _fresh(path):
    if os.path.exists(path):
        shutil.rmtree(path)
    return path


def _nominal(name):
    from jaxarm import models

    return models.bundled(name, **({"quiet": True} if name == "puma560" else {}))


def _prediction(arm, csv, joints, delay) -> list:
    """RMS per joint of ``arm`` predicting the log ``csv``: only the segment starts fitted."""
    from jaxarm.identify import Spec, identify, read_log

    fit = identify([read_log(csv, joints)], arm, spec=Spec(links=False, joints=()), delays=(delay,), sigma_q=NOISE)
    return fit.rms.tolist()


def _run_exported(mujoco, truth, xml, q_d, x0):
    """The exported actuators on the MuJoCo arm with its payload and friction: ctrl = q_d each step."""
    from jaxarm.plants import to_mjcf

    actuator = ET.tostring(ET.parse(xml).getroot().find("actuator"), encoding="unicode")
    from experiments.worked_example import track

    m = mujoco.MjModel.from_xml_string(to_mjcf(truth.arm, timestep=T, payload=truth.payload, actuators=actuator))
    return track(mujoco, m, q_d, x0)


def run(args) -> int:
    import mujoco

    from jaxarm.plants import joint_names
    from tuning import export, identify, optimize

    from experiments.worked_example import _compare, _figure

    name, out = args.arm, args.out
    os.makedirs(out, exist_ok=True)
    nominal = _nominal(name)
    joints = joint_names(nominal)
    n = nominal.n_joints
    truth = arm_logs.true_arm(nominal, seed=0, payload_mass=PAYLOAD_MASS[name], coulomb=COULOMB)
    # 1. the excitation
    ex_dir = _fresh(os.path.join(out, "excitation"))
    period, cycles = (2.0, 1) if args.quick else (4.0, 2)
    assert identify.main(["--design", "--arm", name, "--out", ex_dir, "--period", repr(period), "--harmonics", "4",
                          "--cycles", str(cycles), "--design-steps", "20" if args.quick else "100", "--quiet"]) == 0
    lines = open(os.path.join(ex_dir, "excitation.csv")).read().splitlines()
    cols = dict(zip(lines[0].split(","), np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]]).T))
    q_d = np.stack([cols[f"{j}.position"] for j in joints], 1)
    qd_d = np.stack([cols[f"{j}.velocity"] for j in joints], 1)
    # 2. the robot runs it without and with the payload, and a held-out motion with it
    rng = np.random.default_rng(0)
    paths = {}
    for key, carried in (("log", False), ("payload_log", True)):
        q, tau = arm_logs.run(truth, q_d, qd_d, T, carried=carried)
        paths[key] = arm_logs.write_csv(os.path.join(out, f"excitation_{key}.csv"), T,
                                        arm_logs.measured(q, DELAY, NOISE, QUANTUM, rng), tau, joints)
    hq, hqd = arm_logs.reference(n, arm_logs.HOME[name], 1.0 if args.quick else 2.0, T, seed=7, amplitude=0.3)
    q, tau = arm_logs.run(truth, hq, hqd, T, carried=True)
    held = arm_logs.write_csv(os.path.join(out, "held_out_log.csv"), T, arm_logs.measured(q, DELAY, NOISE, QUANTUM, rng),
                              tau, joints)
    # 3. identification, and the held-out prediction of the identified and the nominal model
    id_dir = _fresh(os.path.join(out, "identified"))
    assert identify.main([paths["log"], "--payload-log", paths["payload_log"], "--arm", name, "--out", id_dir,
                          "--delays", "0,1,2", "--noise", repr(NOISE), "--coulomb-model", "stiction", "--quiet"]) == 0
    fit = json.load(open(os.path.join(id_dir, "identified.json")))
    truth_pi = arm_logs.true_linear(truth.arm, truth.payload)
    params = []
    for prm in fit["parameters"]:
        if prm["identifiable"] and prm["name"] in truth_pi:
            err = prm["estimate"] - truth_pi[prm["name"]]
            params.append({"name": prm["name"], "truth": truth_pi[prm["name"]], "estimate": prm["estimate"],
                           "stderr": prm["stderr"], "error_in_stderr": err / prm["stderr"], "nominal": prm["nominal"]})
    z = [abs(c["estimate"] - sum(v * truth_pi[k] for k, v in c["terms"].items())) / c["stderr"]
         for c in fit["combinations"]]
    from tuning.build import build_plant
    from tuning.config import TuneConfig

    identified = build_plant(TuneConfig.from_toml(os.path.join(id_dir, "config.toml")).validate())
    from jaxarm.identify.model import physical

    predicted = {"identified": _prediction(identified, held, joints, fit["delay_samples"]),
                 "nominal": _prediction(physical(nominal)[0], held, joints, fit["delay_samples"])}
    # 4. tuning on the identified model; 5. export, and the export on the robot
    budget = ["--iterations", "3" if args.quick else "20", "--starts", "2" if args.quick else "4",
              "--explore", "8" if args.quick else "32", "--duration", "0.5" if args.quick else "1"]
    tdir = _fresh(os.path.join(out, "tuned_identified"))
    assert optimize.main(["--config", os.path.join(id_dir, "config.toml"), "--delay", "0", "--law", "mujoco_position",
                          "--float64", "--out", tdir, *budget, "--quiet"]) in (0, None)
    result = json.load(open(os.path.join(tdir, "result.json")))
    xml = os.path.join(out, "actuators_identified.xml")
    assert export.main([os.path.join(tdir, "result.json"), "--format", "mujoco", "--out", xml]) == 0
    runs = {"identified": _compare(mujoco, result, xml, lambda qd, x0: _run_exported(mujoco, truth, xml, qd, x0))}
    res = {"arm": name, "delay_found": fit["delay_samples"], "delay_true": DELAY, "noise_rad": NOISE,
           "quantum_rad": QUANTUM, "payload_true": {k: np.asarray(v).tolist() for k, v in truth.payload.items()},
           "payload_found": fit["payload"], "residual_rms_rad": fit["residual_rms_rad"],
           "time_s": fit.get("time_s"), "parameters": params,
           "combinations_within_3_stderr": [int(np.sum(np.array(z) < 3)), len(z)],
           "held_out_prediction_rms_rad": predicted,
           "tuned": {k: {kk: vv for kk, vv in v.items() if kk != "traces"} for k, v in runs.items()}}
    save_json(out, "results.json", res)
    _figure(runs, out, joints)
    within = sum(abs(p["error_in_stderr"]) < 3 for p in params)
    lines = [f"{name}: {within} of {len(params)} identifiable parameters and {res['combinations_within_3_stderr'][0]} "
             f"of {len(z)} combinations the data determine within 3 standard errors of the truth", "",
             "| identifiable parameter | truth | estimate | error / SE | nominal |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {r['name']} | {r['truth']:.4g} | {r['estimate']:.4g} | {r['error_in_stderr']:+.2f} | "
              f"{r['nominal']:.4g} |" for r in params]
    pl = fit["payload"]
    lines += ["", f"payload found: {pl['mass']:.4g} +- {pl['mass_stderr']:.2g} kg (true {truth.payload['mass']:g} kg)",
              f"delay found: {fit['delay_samples']} samples (true {DELAY}); residual "
              f"{max(fit['residual_rms_rad']):.3g} rad RMS at most (noise {NOISE:g}, quantum {QUANTUM:.2g})", "",
              "| held-out prediction, RMS per joint (rad) | " + " | ".join(joints) + " |",
              "| --- |" + " --- |" * n]
    for k, v in predicted.items():
        lines.append(f"| {k} model | " + " | ".join(f"{x:.2e}" for x in v) + " |")
    lines += ["", "| tuned on | MuJoCo tracking RMS (rad) | jaxarm's prediction (rad) | gap max (rad) |",
              "| --- | --- | --- | --- |"]
    for k, r in runs.items():
        lines.append(f"| {k} | {r['mujoco_rms']:.4e} | {r['predicted_rms']:.4e} | {r['gap_max']:.2e} |")
    return report(out, "table.md", lines)
