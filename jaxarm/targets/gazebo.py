"""Gazebo's JointPositionController: gz::math::PID on the position error, run every physics step.

Transcribed from gz-sim ``src/systems/joint_position_controller/JointPositionController.cc`` and
gz-math ``src/PID.cc`` (``PID::Update(error, dt)``).  Gazebo's error is e' = q - q_cmd; with
e = q_d - q = -e' the force it applies each step T is

    I_k = clamp(I_{k-1} + ki T e_k, -i_max, -i_min)        (the integral term, before the output)
    u_k = clamp(cmd_offset + kp e_k + I_k + kd (e_k - e_{k-1}) / T, cmd_min, cmd_max)

with e_{-1} = 0 (``pErrLast`` starts at zero, so the first step differences the whole initial
error: a derivative kick of kd e_0 / T).  The derivative is the backward difference of the error,
not a measured rate, and there is no velocity reference.  Here i_max = -i_min = ``i_clamp`` and
cmd_max = -cmd_min = the simulation's torque limit.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax.numpy as jnp

from jaxarm.controllers import Controller, Gains


class GazeboPIDState(NamedTuple):
    integral: Any  # I: the integral term
    e_last: Any  # the previous step's error (0 before the first)


@functools.cache
def gazebo_pid(i_clamp: float = math.inf, cmd_offset: float = 0.0) -> Controller:
    """JointPositionController's force law with gains kp = p_gain, kv = d_gain, ki = i_gain."""
    for name, v in (("i_clamp", i_clamp), ("cmd_offset", cmd_offset)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
            raise ValueError(f"{name} must be a number (got {v!r})")
    if i_clamp < 0:
        raise ValueError(f"i_clamp must be in [0, inf] (got {i_clamp!r})")
    if not math.isfinite(cmd_offset):
        raise ValueError(f"cmd_offset must be finite (got {cmd_offset!r})")
    ic = float(i_clamp)

    def init(n, dtype):
        z = jnp.zeros(n, dtype)
        return GazeboPIDState(z, z)

    def step(gains, state, plant, obs, ref, dt):
        e = ref.q - obs.q
        integral = jnp.clip(state.integral + gains.ki * dt * e, -ic, ic)
        u = cmd_offset + gains.kp * e + integral + gains.kv * (e - state.e_last) / dt
        return jnp.clip(u, -obs.u_max, obs.u_max), GazeboPIDState(integral, e)

    # the differenced error is a rate estimate the independent-joint model does not have: no loop model
    name = "gazebo_pid" if (ic, cmd_offset) == (math.inf, 0.0) else f"gazebo_pid(i_clamp={ic:g})"
    return Controller(init, step, name, integrating=True, params=Gains(), loop_model=None)
