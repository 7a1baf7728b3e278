"""From a TuneConfig to the simulator's objects: law, trajectory, plant, sensor, actuator, Simulation.

The builders read a configuration and nothing else of the tuner's, so the scenario set
(:mod:`tuning.scenarios`) and the problem (:mod:`tuning.problem`) both build on them.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import numpy as np

import jaxarm as ja
from tuning import arms

if TYPE_CHECKING:
    from tuning.config import TuneConfig


TARGET_LAWS = ("ros2_pid", "mujoco_position", "gazebo_pid")  # other controllers' own laws (jaxarm.targets)


def build_controller(cfg: TuneConfig) -> ja.Controller:
    if cfg.law == "ros2_pid":
        return _scheduled(cfg, ja.ros2_pid(cfg.control_toolbox, cfg.ros2_antiwindup, cfg.i_clamp, cfg.tracking_time))
    if cfg.law == "gazebo_pid":
        return _scheduled(cfg, ja.gazebo_pid(cfg.i_clamp))
    law = ja.get_law(cfg.law)
    if cfg.antiwindup != "none" and not law.integrating:
        raise ValueError(f"antiwindup {cfg.antiwindup!r} needs an integrating law; {cfg.law!r} has no integrator")
    law = ja.with_antiwindup(law, cfg.antiwindup, tracking_time=cfg.tracking_time, alpha=cfg.alpha)
    return _scheduled(cfg, law)


def _scheduled(cfg: TuneConfig, law: ja.Controller) -> ja.Controller:
    """``law`` with its gains scheduled on ``cfg.gain_schedule`` harmonics (the law itself at 0)."""
    if not cfg.gain_schedule:
        return law
    if law.loop_model is None:
        raise ValueError(f"gain_schedule: law {law.name!r} has no linear-loop model to check a schedule's margins "
                         "with (use 'off')")
    if cfg.n_joints < 2:
        raise ValueError("gain_schedule: a one-joint arm's inertia does not vary; the schedule has nothing to follow "
                         "(use 'off')")
    return ja.scheduled(law, ja.FourierBasis(cfg.gain_schedule), cfg.n_joints)


def _joints(cfg: TuneConfig, v):
    return np.broadcast_to(np.asarray(v, float), (cfg.n_joints,))


def build_trajectory(cfg: TuneConfig):
    """The desired motion: a sinusoid about ``offset``, or a setpoint/quintic move from ``offset`` to ``target``."""
    vec = lambda v: _joints(cfg, v)  # noqa: E731
    if cfg.trajectory in ("sinusoid", "book"):
        return ja.Sinusoid(amplitude=vec(cfg.amplitude), period=cfg.period, phase=vec(cfg.phase),
                           offset=vec(cfg.offset))
    if cfg.trajectory == "setpoint":
        return ja.SetPoint(q_final=vec(cfg.target), q_initial=vec(cfg.offset))
    return ja.Quintic(q0=vec(cfg.offset), qf=vec(cfg.target), duration=cfg.move_time)


def build_plant(cfg: TuneConfig) -> ja.RigidArm:
    """The configured arm (:mod:`tuning.arms`): a registered closed form built from the configuration (the
    book's: masses, lengths, gravity, friction), or a model (registered or URDF) with ``mass_scale`` on its
    links, the configured friction and armature, and ``payload`` at the end (at ``payload_com`` in the tool frame,
    with ``payload_inertia`` per kg about its centre)."""
    if arms.closed_form(cfg.arm):  # the registry's closed forms build from the configuration (the book's arm)
        return arms.ARMS[cfg.arm].configured(cfg)
    arm = arms.scaled(arms.load(cfg.arm, cfg.tip), cfg.mass_scale)
    change = {k: _joints(cfg, getattr(cfg, k)) for k in ("fv", "fc", "armature") if getattr(cfg, k)}
    if cfg.coulomb_model != arm.fc_model:
        change["fc_model"] = cfg.coulomb_model
    if change:
        arm = dataclasses.replace(arm, **change)
    if cfg.payload:
        inertia = None
        if cfg.payload_inertia:  # per kg of payload: a scenario's payload change scales it
            xx, xy, xz, yy, yz, zz = cfg.payload_inertia
            inertia = cfg.payload * np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        arm = ja.add_payload(arm, cfg.payload, com=tuple(cfg.payload_com) or (0.0, 0.0, 0.0), inertia=inertia)
    # the stiction model's compliance from this plant's M(0), as MuJoCo computes it for the model it runs, once
    # here rather than in every dynamics call of the rollout
    return arm.resolved()


def build_sensor(cfg: TuneConfig) -> ja.Sensor:
    return ja.Sensor(quantum=cfg.quantum or None, noise_std=cfg.noise_std or None,
                     rate_noise_std=cfg.rate_noise_std or None,
                     delay=cfg.delay, velocity=cfg.velocity, rate_pole=cfg.rate_pole)


def build_actuator(cfg: TuneConfig) -> ja.Actuator:
    return ja.Actuator(rate_limit=None if cfg.rate_limit == float("inf") else cfg.rate_limit,
                       time_constant=cfg.time_constant or None)


def build_simulation(cfg: TuneConfig, saturation: str = "hard") -> ja.Simulation:
    """The configured closed loop: law, plant, trajectory, control period T and plant step dt, sensors, actuator."""
    return ja.Simulation(
        controller=build_controller(cfg),
        plant=build_plant(cfg),
        trajectory=build_trajectory(cfg),
        x0=np.asarray(cfg.x0) if cfg.x0 else None,
        dt=cfg.dt,
        duration=cfg.duration,
        control_period=cfg.control_period,
        u_max=_joints(cfg, cfg.u_max),
        saturation=saturation,
        sensor=build_sensor(cfg),
        actuator=build_actuator(cfg),
        key=jax.random.PRNGKey(cfg.noise_seed),
        tau_d=_joints(cfg, cfg.tau_d),
        cost_window=tuple(cfg.cost_window),
        chatter_jump=cfg.chatter_jump or None,
        dtype="float64" if cfg.float64 else "float32",
    )
