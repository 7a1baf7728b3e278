"""The actuator between a law's command and the plant: saturation, rate limit, first-order lag.

Per RK step of length dt the command u_cmd (held over the control period)
goes through

1. saturation at u_max (:func:`saturate`, the clip of Example 3.4-4, eq. 4);
2. a rate limit: the output moves toward the saturated command by at most
   ``rate_limit * dt`` per step (|du/dt| <= rate_limit);
3. a first-order lag tau u' = r - u (``time_constant`` tau, the current loop's
   bandwidth 1/tau), solved exactly over the step with r held: the torque
   applied over the step is the lag output's mean over it,
   r + (u - r)(tau/dt)(1 - exp(-dt/tau)), and u ends at r + (u - r) exp(-dt/tau).

Rate limit and lag are optional (``None``, the default, leaves them out of the
compiled code); the actuator state starts at the first saturated command, as
a drive that is enabled holding its first command.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxarm._pytree import check_positive, check_shape, pytree_dataclass

SATURATIONS = ("hard", "smooth", "surrogate")
SMOOTH_WIDTH = 0.05


def saturate(u, u_max, kind):
    """Clip u to [-u_max, u_max]; an infinite limit passes u through.

    ``"hard"`` is the actuator (Example 3.4-4, eq. 4).  ``"smooth"`` is a
    differentiable stand-in for optimisation: with w = 0.05 u_max,
    u - w softplus((u - u_max)/w) + w softplus((-u - u_max)/w) -- within 0.2 %
    of u up to 0.7 u_max and always inside the limit, with a rounded knee
    (a tanh would already give 0.69 u_max at 0.86 u_max, where the book's arm
    holds itself against gravity).
    ``"surrogate"`` is the hard clip's value with the smooth model's
    derivative: rollouts equal the hard model's, while a forward- or
    reverse-mode derivative sees the rounded knee, so that Gauss-Newton
    directions account for samples near the limit on either side of it
    (the hard clip's one-sided slope, 1 inside and 0 outside, changes with
    every sample that enters or leaves saturation).
    """
    if kind == "hard":
        return jnp.clip(u, -u_max, u_max)
    if kind == "surrogate":
        return _surrogate(u, jnp.asarray(u_max, jnp.result_type(u)))
    return _smooth(u, u_max)


def _smooth(u, u_max):
    finite = jnp.isfinite(u_max)
    w = SMOOTH_WIDTH * jnp.where(finite, u_max, 1.0)
    lim = jnp.where(finite, u_max, 0.0)
    sp = jax.nn.softplus
    near = u - w * sp((u - lim) / w) + w * sp((-u - lim) / w)  # exact for |u| small
    upper = lambda x: lim - w * sp((lim - x) / w) + w * sp((-x - lim) / w)  # same, exact for x large
    soft = jnp.where(jnp.abs(u) < lim / 2, near, jnp.where(u >= 0, upper(u), -upper(-u)))
    return jnp.where(finite, soft, u)


@jax.custom_jvp
def _surrogate(u, u_max):
    return jnp.clip(u, -u_max, u_max)


@_surrogate.defjvp
def _surrogate_jvp(primals, tangents):
    u, u_max = primals
    _, dy = jax.jvp(_smooth, primals, tangents)  # the smooth model's tangent at the same point
    return jnp.clip(u, -u_max, u_max), dy


@pytree_dataclass
class Actuator:
    """Drive dynamics beyond the clip (plant-input units: N m for a bare arm, V for a motor).

    rate_limit     |du/dt| bound per joint (units/s), > 0; ``None`` = none
    time_constant  first-order lag tau per joint (s), > 0; ``None`` = none
    """

    rate_limit: Any = None
    time_constant: Any = None

    def __post_init__(self):
        for name in ("rate_limit", "time_constant"):
            if getattr(self, name) is not None:
                check_positive(f"actuator.{name}", getattr(self, name))

    def check_joints(self, n: int) -> None:
        for name in ("rate_limit", "time_constant"):
            if getattr(self, name) is not None:
                check_shape(f"actuator.{name}", getattr(self, name), n)

    @property
    def dynamic(self) -> bool:
        """True when the actuator has a state (rate limit or lag)."""
        return self.rate_limit is not None or self.time_constant is not None


class ActuatorState(NamedTuple):
    u: Any  # actuator output at the start of the step
    started: Any


def init(n, dtype) -> ActuatorState:
    return ActuatorState(jnp.zeros(n, dtype), jnp.zeros((), bool))


def step(act: Actuator, state: ActuatorState, u_sat, dt):
    """(input applied over this RK step, new state) for the saturated command ``u_sat``."""
    u = jnp.where(state.started, state.u, u_sat)
    r = u_sat
    if act.rate_limit is not None:
        r = u + jnp.clip(u_sat - u, -act.rate_limit * dt, act.rate_limit * dt)
    if act.time_constant is None:
        return r, ActuatorState(r, jnp.ones((), bool))
    x = dt / act.time_constant
    decay = jnp.exp(-x)
    mean = r + (u - r) * (-jnp.expm1(-x) / x)
    return mean, ActuatorState(r + (u - r) * decay, jnp.ones((), bool))
