"""From a simulated robot and back: design, log, identify, tune, export, and run the export on the robot.

MuJoCo, an independent simulator, stands for the robot: the planar two-link arm of
tests/data/planar_two_link.urdf with every inertial parameter changed, viscous friction and
armature it does not declare, a payload it carries on the last link (a rigid body of its own, off
the tool frame's origin), and a logger that reads the joints one sample late with 1e-4 rad of
noise.  jaxarm is told only the URDF, and which log carried the payload.  In one run:

1. ``python -m tuning.identify --design`` writes an excitation within the URDF's limits;
2. MuJoCo runs it under a PD law (its own bias forces added), once without the payload and once
   with it, and logs both as CSV;
3. ``python -m tuning.identify LOG --payload-log LOG`` fits the arm, the payload, the friction, the
   armature and the delay to the two logs, and its model of the loaded arm predicts a held-out
   MuJoCo run with the payload;
4. ``python -m tuning.optimize --law mujoco_position`` tunes MuJoCo position actuators on the
   identified model (carrying the identified payload), and again on the nominal URDF for comparison;
5. ``python -m tuning.export --format mujoco`` writes both as MJCF actuators, which run on the MuJoCo
   arm with its payload, next to what jaxarm predicted for them.

``--arm puma560`` or ``--arm panda`` runs the same on a 6- or 7-joint arm, with Coulomb friction
(MuJoCo's frictionloss) besides (:mod:`experiments.worked_arm`).

Needs the ``mujoco`` package (a test extra).  The logger's delay is identified and reported; the
tuning runs with no measurement delay, since MuJoCo's actuators read the true state.
"""

from __future__ import annotations

import json
import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from experiments._common import parser, plt, report, save_figure, save_json

URDF = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "data",
                    "planar_two_link.urdf")
JOINTS = ("shoulder", "elbow")
TRUTH = {  # the robot: link frames as the URDF's; centres and inertias (about the centre) in them
    "mass": [1.3, 0.8], "com": [[0.9, 0.05, 0.0], [0.95, -0.04, 0.0]],
    "inertia": [[0.01, 0.02, 0.03], [0.01, 0.015, 0.02]], "fv": [0.4, 0.2], "armature": [0.05, 0.02],
}
PAYLOAD = {"mass": 0.5, "com": [1.0, 0.03, 0.0], "inertia": [1e-3, 1e-3, 1.5e-3]}  # in the tool frame (link 2's)
DELAY, NOISE, T = 1, 1e-4, 1e-3


def _mjcf(actuators: str = "", payload: bool = True) -> str:
    from jaxarm.plants.serial import STANDARD_GRAVITY

    c, i = TRUTH["com"], TRUTH["inertia"]
    fmt = lambda v: " ".join(repr(float(x)) for x in v)  # noqa: E731
    load = (f'<body name="payload"><inertial pos="{fmt(PAYLOAD["com"])}" mass="{PAYLOAD["mass"]!r}" '
            f'diaginertia="{fmt(PAYLOAD["inertia"])}"/></body>')  # welded to link 2
    return f"""<mujoco model="planar">
  <option gravity="0 0 -{STANDARD_GRAVITY!r}" integrator="RK4" timestep="{T!r}"/>
  <worldbody>
    <body name="upper" quat="{float(np.cos(np.pi / 4))!r} {float(np.sin(np.pi / 4))!r} 0 0">
      <joint name="shoulder" axis="0 0 1" damping="{TRUTH['fv'][0]!r}" armature="{TRUTH['armature'][0]!r}"/>
      <inertial pos="{fmt(c[0])}" mass="{TRUTH['mass'][0]!r}" diaginertia="{fmt(i[0])}"/>
      <body name="fore" pos="1 0 0">
        <joint name="elbow" axis="0 0 1" damping="{TRUTH['fv'][1]!r}" armature="{TRUTH['armature'][1]!r}"/>
        <inertial pos="{fmt(c[1])}" mass="{TRUTH['mass'][1]!r}" diaginertia="{fmt(i[1])}"/>
        {load if payload else ""}
      </body>
    </body>
  </worldbody>
  {actuators}
</mujoco>"""


def _pd_run(mujoco, q_d, qd_d, x0, payload=True):
    """The robot (with its payload or without) under PD + its bias forces tracking (q_d, qd_d): true positions
    and applied torques."""
    m = mujoco.MjModel.from_xml_string(_mjcf(payload=payload))
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = x0[:2], x0[2:]
    N = len(q_d)
    q, tau = np.zeros((N, 2)), np.zeros((N, 2))
    for k in range(N):
        q[k] = d.qpos
        mujoco.mj_forward(m, d)
        tau[k] = [400.0, 200.0] * (q_d[k] - d.qpos) + [40.0, 20.0] * (qd_d[k] - d.qvel) + d.qfrc_bias
        d.qfrc_applied[:] = tau[k]
        mujoco.mj_step(m, d)
    return q, tau


def _log_csv(path, q, tau, rng):
    """What the logger wrote: positions DELAY samples late with noise, the torques on time."""
    N = len(q) - DELAY
    q_meas = q[:N] + NOISE * rng.normal(size=(N, 2))  # sample k + DELAY holds the position at k
    rows = ["t," + ",".join(f"{j}.position,{j}.effort" for j in JOINTS)]
    for k in range(N):
        qk = q_meas[k - DELAY] if k >= DELAY else q_meas[0]
        rows.append(",".join(repr(float(v)) for v in [k * T, qk[0], tau[k][0], qk[1], tau[k][1]]))
    with open(path, "w") as f:
        f.write("\n".join(rows) + "\n")
    return path


def _run_exported(mujoco, mjcf_path, q_d, x0):
    """The exported actuators on the robot: ctrl = q_d each step."""
    exported = ET.parse(mjcf_path).getroot()
    model = ET.fromstring(_mjcf())
    model.append(exported.find("actuator"))
    return track(mujoco, mujoco.MjModel.from_xml_string(ET.tostring(model, encoding="unicode")), q_d, x0)


def track(mujoco, m, q_d, x0):
    """The MuJoCo model ``m``'s positions from the state ``x0`` with its position actuators' ctrl = q_d each step."""
    d = mujoco.MjData(m)
    n = m.nq
    d.qpos[:], d.qvel[:] = x0[:n], x0[n:]
    q = np.zeros_like(q_d)
    for k in range(len(q_d)):
        q[k] = d.qpos
        d.ctrl[:] = q_d[k]
        mujoco.mj_step(m, d)
    return q


def main(argv=None) -> int:
    p = parser("worked_example", __doc__)
    p.add_argument("--arm", choices=("planar", "puma560", "panda"), default="planar",
                   help="the robot: the planar two-link URDF, or a bundled 6- or 7-joint arm")
    args = p.parse_args(argv)
    if args.arm != "planar":
        from experiments import worked_arm

        if args.out == p.get_default("out"):
            args.out += f"_{args.arm}"  # beside the planar example's outputs, not over them
        return worked_arm.run(args)
    import mujoco

    from tuning import export, identify, optimize

    out = args.out
    os.makedirs(out, exist_ok=True)
    quiet = ["--quiet"]
    # 1. the excitation
    design = ["--period", "3", "--harmonics", "4", "--cycles", "1", "--design-steps", "100" if args.quick else "400"]
    ex_dir = os.path.join(out, "excitation")
    if os.path.exists(ex_dir):
        import shutil

        shutil.rmtree(ex_dir)
    assert identify.main(["--design", "--arm", URDF, "--out", ex_dir, *design]) == 0
    lines = open(os.path.join(ex_dir, "excitation.csv")).read().splitlines()
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    cols = dict(zip(lines[0].split(","), data.T))
    q_d = np.stack([cols[f"{j}.position"] for j in JOINTS], 1)
    qd_d = np.stack([cols[f"{j}.velocity"] for j in JOINTS], 1)
    x0 = np.concatenate([q_d[0], qd_d[0]])
    # 2. the robot runs it, and a held-out motion
    rng = np.random.default_rng(0)
    q, tau = _pd_run(mujoco, q_d, qd_d, x0, payload=False)
    log = _log_csv(os.path.join(out, "excitation_log.csv"), q, tau, rng)
    q, tau = _pd_run(mujoco, q_d, qd_d, x0)
    loaded_log = _log_csv(os.path.join(out, "excitation_payload_log.csv"), q, tau, rng)
    th = np.arange(1000) * T
    w = 2 * math.pi / 0.9
    hq = np.array([0.3, 0.2]) + np.array([0.5, 0.8]) * np.sin(w * th[:, None] + np.array([0.0, -0.5]))
    hqd = np.array([0.5, 0.8]) * w * np.cos(w * th[:, None] + np.array([0.0, -0.5]))
    q_h, tau_h = _pd_run(mujoco, hq, hqd, np.concatenate([hq[0], hqd[0]]))
    held = _log_csv(os.path.join(out, "held_out_log.csv"), q_h, tau_h, rng)
    # 3. identification
    id_dir = os.path.join(out, "identified")
    if os.path.exists(id_dir):
        import shutil

        shutil.rmtree(id_dir)
    assert identify.main([log, "--payload-log", loaded_log, "--arm", URDF, "--out", id_dir, "--delays", "0,1,2",
                          "--noise", repr(NOISE), *quiet]) == 0
    fit = json.load(open(os.path.join(id_dir, "identified.json")))
    truth = _true_parameters()
    params = []
    for prm in fit["parameters"]:
        if prm["identifiable"] and prm["name"] in truth:
            err = prm["estimate"] - truth[prm["name"]]
            params.append({"name": prm["name"], "truth": truth[prm["name"]], "estimate": prm["estimate"],
                           "stderr": prm["stderr"], "error_in_stderr": err / prm["stderr"],
                           "nominal": prm["nominal"]})
    predicted = _held_out_prediction(id_dir, held)
    # 4. tuning on the identified model and on the nominal URDF; 5. export and run on the robot
    budget = ["--iterations", "4" if args.quick else "30", "--starts", "2" if args.quick else "4",
              "--explore", "8" if args.quick else "64", "--duration", "1" if args.quick else "2"]
    runs = {}
    for name, src in (("identified", ["--config", os.path.join(id_dir, "config.toml"), "--delay", "0"]),
                      ("nominal", ["--arm", URDF])):
        tdir = os.path.join(out, f"tuned_{name}")
        if os.path.exists(tdir):
            import shutil

            shutil.rmtree(tdir)
        assert optimize.main([*src, "--law", "mujoco_position", "--float64", "--out", tdir, *budget, *quiet]) in (0, None)
        result = json.load(open(os.path.join(tdir, "result.json")))
        xml = os.path.join(out, f"actuators_{name}.xml")
        assert export.main([os.path.join(tdir, "result.json"), "--format", "mujoco", "--out", xml]) == 0
        runs[name] = _compare(mujoco, result, xml)
    res = {"delay_found": fit["delay_samples"], "delay_true": DELAY, "payload_true": PAYLOAD,
           "payload_found": fit["payload"], "determined_combinations":
           fit["determined_combinations"], "residual_rms_rad": fit["residual_rms_rad"], "parameters": params,
           "held_out_prediction_rms_rad": predicted, "tuned": {k: {kk: vv for kk, vv in v.items() if kk != "traces"}
                                                              for k, v in runs.items()}}
    save_json(out, "results.json", res)
    _figure(runs, out)
    lines = ["| identifiable parameter | truth | estimate | error / SE | nominal |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {r['name']} | {r['truth']:.4g} | {r['estimate']:.4g} | {r['error_in_stderr']:+.2f} | "
              f"{r['nominal']:.4g} |" for r in params]
    pl = fit["payload"]
    lines += ["", f"payload found: {pl['mass']:.4g} +- {pl['mass_stderr']:.2g} kg at "
              f"({', '.join(f'{x:.3g}' for x in pl['com'])}) m (true {PAYLOAD['mass']:g} kg at "
              f"({', '.join(f'{x:g}' for x in PAYLOAD['com'])}) m, tool frame)"]
    lines += ["", f"delay found: {fit['delay_samples']} samples (true {DELAY}); held-out prediction (with the payload) "
              f"{', '.join(f'{x:.2e}' for x in predicted)} rad RMS per joint", "",
              "| tuned on | kp | kv | MuJoCo tracking RMS (rad) | jaxarm's prediction (rad) | gap max (rad) |",
              "| --- | --- | --- | --- | --- | --- |"]
    for name, r in runs.items():
        lines.append(f"| {name} | {', '.join(f'{x:.1f}' for x in r['kp'])} | {', '.join(f'{x:.1f}' for x in r['kv'])}"
                     f" | {r['mujoco_rms']:.4e} | {r['predicted_rms']:.4e} | {r['gap_max']:.2e} |")
    return report(out, "table.md", lines)


def _true_parameters() -> dict:
    """The robot's linear parameters by name (pi of jaxarm.identify.model), from TRUTH."""
    import dataclasses

    from jaxarm.identify.model import Spec, initial_theta, layout, payload_in_joint_frame
    from jaxarm.plants import from_urdf

    arm = dataclasses.replace(from_urdf(URDF), mass=np.array(TRUTH["mass"]), com=np.array(TRUTH["com"]),
                              inertia=np.array([np.diag(v) for v in TRUTH["inertia"]]), fv=np.array(TRUTH["fv"]),
                              fc=None, armature=np.array(TRUTH["armature"]))
    lay = layout(arm, Spec(payload=True), coordinates="linear")
    load = payload_in_joint_frame(arm, PAYLOAD["mass"], PAYLOAD["com"], np.diag(PAYLOAD["inertia"]))
    return dict(zip(lay.names, initial_theta(arm, lay, load).tolist()))


def _held_out_prediction(id_dir, held_csv):
    """The identified arm (its URDF and config, the payload on) predicting the held-out log, taken with the payload:
    only segment starts fitted."""
    from jaxarm.identify import Spec, identify, read_log
    from tuning.build import build_plant
    from tuning.config import TuneConfig

    cfg = TuneConfig.from_toml(os.path.join(id_dir, "config.toml")).validate()
    arm = build_plant(cfg)
    log = read_log(held_csv, JOINTS)
    fit = identify([log], arm, spec=Spec(links=False, joints=()), delays=(cfg.delay,), sigma_q=NOISE)
    return fit.rms.tolist()


def _compare(mujoco, result, xml, run_exported=None):
    """The exported actuators on the robot against jaxarm's rollout of the tuned law on the tuned model;
    ``run_exported(q_d, x0)``: the robot's positions under them (default the planar robot's)."""
    import jaxarm as ja
    from tuning.build import build_simulation
    from tuning.config import TuneConfig

    cfg = TuneConfig.from_dict(result["config"]).validate()
    g = result["tuned"]["gains"]
    gains = ja.Gains(np.asarray(g["kp"]), np.asarray(g["kv"]))
    tr = ja.rollout(build_simulation(cfg), gains)
    q_pred, q_d = np.asarray(tr.q), np.asarray(tr.q_d)
    x0 = np.concatenate([q_pred[0], np.asarray(tr.qdot)[0]])
    q_mj = _run_exported(mujoco, xml, q_d, x0) if run_exported is None else run_exported(q_d, x0)
    skip = len(q_d) // 4
    return {"kp": list(g["kp"]), "kv": list(g["kv"]),
            "mujoco_rms": float(np.sqrt(np.mean((q_mj[skip:] - q_d[skip:]) ** 2))),
            "predicted_rms": float(np.sqrt(np.mean((q_pred[skip:] - q_d[skip:]) ** 2))),
            "gap_max": float(np.max(np.abs(q_mj - q_pred))),
            "traces": {"t": np.asarray(tr.t), "q_d": q_d, "q_pred": q_pred, "q_mj": q_mj}}


def _figure(runs, out, joints=JOINTS):
    fig, axes = plt.subplots(len(joints), 1, figsize=(9, 2.5 * len(joints)), sharex=True)
    for j in range(len(joints)):
        ax = axes[j]
        for c, (name, r) in enumerate(runs.items()):
            tr = r["traces"]
            ax.plot(tr["t"], tr["q_mj"][:, j] - tr["q_d"][:, j], f"C{c}-", lw=1.0, label=f"{name}: MuJoCo")
            ax.plot(tr["t"], tr["q_pred"][:, j] - tr["q_d"][:, j], f"C{c}--", lw=0.8,
                    label=f"{name}: jaxarm's prediction")
        ax.set_ylabel(f"{joints[j]} error (rad)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title("exported MuJoCo position actuators on the robot, tuned on the " + " and the ".join(runs)
                      + " model", fontsize=9)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    save_figure(fig, out, "tracking.png")


if __name__ == "__main__":
    raise SystemExit(main())
