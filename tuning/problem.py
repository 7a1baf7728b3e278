"""From a TuneConfig to the objective the optimisers see.

A :class:`Problem` holds two simulations of the same scenario: ``train``
(the saturation model used for gradients, smooth by default) and ``final``
(hard-clipped torques, the model every reported number comes from).  Its
objective maps log-gain vectors theta to scalar costs through the one rollout
of :mod:`jaxarm`; :func:`value_and_grad` differentiates it by forward mode
(one tangent per parameter, memory independent of the horizon) or reverse mode
(the rollout checkpoints every sample and segments of about sqrt(N) samples,
so memory is about 2 sqrt(N) carries for N samples).
"""

from __future__ import annotations

import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jaxarm as ja
from tuning import costs
from tuning.config import TuneConfig
from tuning.params import GainSpace, from_gains, to_gains


class Problem(NamedTuple):
    train: ja.Simulation
    final: ja.Simulation
    space: GainSpace
    spec: costs.CostSpec
    theta0: np.ndarray  # the configured initial gains


def build_controller(cfg: TuneConfig) -> ja.Controller:
    law = ja.get_law(cfg.law)
    if cfg.antiwindup != "none" and not law.integrating:
        raise ValueError(f"antiwindup {cfg.antiwindup!r} needs an integrating law; {cfg.law!r} has no integrator")
    return ja.with_antiwindup(law, cfg.antiwindup, tracking_time=cfg.tracking_time, alpha=cfg.alpha)


def build_trajectory(cfg: TuneConfig):
    if cfg.trajectory in ("sinusoid", "book"):
        vec = lambda v: np.broadcast_to(np.asarray(v, float), (2,))
        return ja.Sinusoid(amplitude=vec(cfg.amplitude), period=cfg.period, phase=vec(cfg.phase),
                           offset=vec(cfg.offset))
    if cfg.trajectory == "setpoint":
        return ja.SetPoint(q_final=np.broadcast_to(cfg.target, (2,)), q_initial=(0.0, 0.0))
    return ja.Quintic(q0=(0.0, 0.0), qf=np.broadcast_to(cfg.target, (2,)), duration=cfg.move_time)


def build_plant(cfg: TuneConfig) -> ja.TwoLinkArm:
    """The book's arm with the configured masses, lengths, gravity, payload (at the end of link 2) and friction."""
    return ja.TwoLinkArm(m1=cfg.m1, m2=cfg.m2 + cfg.payload, a1=cfg.a1, a2=cfg.a2, g=cfg.g,
                         fv=np.broadcast_to(np.asarray(cfg.fv, float), (2,)))


def build_sensor(cfg: TuneConfig) -> ja.Sensor:
    return ja.Sensor(quantum=cfg.quantum or None, noise_std=cfg.noise or None, rate_noise_std=cfg.rate_noise or None,
                     delay=cfg.delay, velocity=cfg.velocity, rate_pole=cfg.rate_pole)


def build_actuator(cfg: TuneConfig) -> ja.Actuator:
    return ja.Actuator(rate_limit=None if cfg.rate_limit == float("inf") else cfg.rate_limit,
                       time_constant=cfg.lag or None)


def build_simulation(cfg: TuneConfig, saturation: str = "hard") -> ja.Simulation:
    """The configured closed loop: law, plant, trajectory, control period T and plant step dt, sensors, actuator."""
    return ja.Simulation(
        controller=build_controller(cfg),
        plant=build_plant(cfg),
        trajectory=build_trajectory(cfg),
        x0=np.asarray(cfg.x0) if cfg.x0 else None,
        dt=cfg.dt,
        duration=cfg.horizon,
        control_period=cfg.control_period,
        u_max=np.broadcast_to(np.asarray(cfg.u_max, float), (2,)),
        saturation=saturation,
        sensor=build_sensor(cfg),
        actuator=build_actuator(cfg),
        key=jax.random.PRNGKey(cfg.noise_seed),
        tau_d=np.broadcast_to(np.asarray(cfg.disturbance, float), (2,)),
        cost_window=tuple(cfg.window),
        chatter_jump=cfg.chatter_jump or None,
        dtype="float64" if cfg.float64 else "float32",
    )


def build_problem(cfg: TuneConfig) -> Problem:
    cfg.validate()
    if cfg.float64:
        ja.enable_float64()
    train = build_simulation(cfg, cfg.train_saturation)
    final = build_simulation(cfg, "hard")
    controller, plant = final.controller, final.plant
    joint = ja.decoupled_joint_model(plant)
    tuned = ("kp", "kv", "ki") if controller.integrating else ("kp", "kv")
    if not cfg.per_joint:
        for k in ("kp", "kv", "ki"):
            if len(getattr(cfg, k)) != 1:
                raise ValueError(f"{k} must be one number for shared gains (got {getattr(cfg, k)}); add per_joint")
    vals = [np.asarray(getattr(cfg, k), float) for k in ("kp", "kv", "ki")]
    vals = [v[0] if v.shape == (1,) else v for v in vals]
    if not controller.integrating:
        vals[2] = 0.0  # a PD law has no ki; report none
    fixed = ja.Gains(*vals)
    space = GainSpace(
        tuned=tuned, n_joints=2, per_joint=cfg.per_joint, fixed=fixed, routh=cfg.routh,
        J=tuple(np.asarray(joint.J, float).tolist()), B=tuple(np.asarray(joint.B, float).tolist()),
    )
    spec = costs.validate(costs.CostSpec(cfg.cost, cfg.effort_weight, cfg.torque_weight))
    return Problem(train, final, space, spec, from_gains(fixed, space))


def objective(sim: ja.Simulation, space: GainSpace, spec: costs.CostSpec) -> Callable:
    """theta -> scalar cost through the rollout."""

    def f(theta):
        return costs.cost(ja.evaluate(sim, to_gains(theta, space)), spec, sim.duration)

    return f


def value_and_grad(f: Callable, mode: str) -> Callable:
    """theta -> (f(theta), grad f(theta)) by ``forward`` or ``reverse`` mode."""
    if mode == "reverse":
        return jax.value_and_grad(f)

    def forward(theta):
        basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
        values, tangents = jax.vmap(lambda v: jax.jvp(f, (theta,), (v,)))(basis)
        return values[0], tangents

    return forward


def sanitize(value, grad):
    """No NaN or inf reaches the optimiser (the rollout already keeps both finite)."""
    grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
    return jnp.where(jnp.isfinite(value), value, costs.DIVERGED_COST), grad


def batched_value_and_grad(problem: Problem, mode: str) -> Callable:
    vg = value_and_grad(objective(problem.train, problem.space, problem.spec), mode)
    return jax.jit(jax.vmap(lambda th: sanitize(*vg(th))))


def batched_cost(sim: ja.Simulation, space: GainSpace, spec: costs.CostSpec) -> Callable:
    return jax.jit(jax.vmap(objective(sim, space, spec)))


def choose_grad_mode(problem: Problem, thetas, repeats: int = 2, wrap=None, args=None):
    """Time both modes on the real batch (after compiling) and return the faster, with the timings.

    ``wrap(value_and_grad_fn)`` builds the function that is timed and returned
    (default: the value-and-gradient function itself), called with ``args``
    (default ``(thetas,)``); the tuner passes its compiled optimiser step, so
    the mode it keeps is never compiled twice.
    """
    wrap = wrap or (lambda fn: fn)
    args = (thetas,) if args is None else args
    timings = {}
    fns = {}
    for mode in ("forward", "reverse"):
        fn = wrap(batched_value_and_grad(problem, mode))
        jax.block_until_ready(fn(*args))
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            best = min(best, time.perf_counter() - t0)
        timings[mode] = best
        fns[mode] = fn
    mode = min(timings, key=timings.get)
    return mode, fns[mode], timings
