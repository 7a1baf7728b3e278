"""MuJoCo's position actuator: force = kp (ctrl - q) - kv qdot, clamped to its forcerange.

A ``<position kp=".." kv="..">`` actuator has gain kp and bias (0, -kp, -kv): it pulls the joint
to ``ctrl`` = q_d and damps the joint's own velocity, not the velocity error, and has no integral
term.  MuJoCo evaluates it once per timestep; with ``timestep`` = the control period T it is
this law held over T.  MuJoCo integrates the arm with its own scheme (semi-implicit Euler, or
``implicitfast``, which treats kv implicitly), not jaxarm's RK4 at dt, so a rollout and a MuJoCo
run of the same gains agree to a tolerance, not to rounding.
"""

from __future__ import annotations

import functools

from jaxarm.controllers import Controller, Gains


def _no_state(n, dtype):
    return ()


@functools.cache
def mujoco_position() -> Controller:
    """The position actuator's law with gains kp and kv (ki is not used: MuJoCo has no integral term)."""

    def step(gains, state, plant, obs, ref, dt):
        return gains.kp * (ref.q - obs.q) - gains.kv * obs.qdot, state

    # about a fixed set point (the loop the margins linearise) it is independent joint PD
    return Controller(_no_state, step, "mujoco_position", params=Gains(), loop_model="independent")
