"""Anti-windup wrappers for integrating laws (any law whose state has ``eps``).

Each takes a controller and returns one; the actuator limit comes from
``obs.u_max``, the same limit the rollout clips at.  With v the unsaturated
command and u = sat(v):

* :func:`clamping` -- conditional integration: on a joint whose command is
  saturated, the integrator is frozen while e has the sign of v (integrating
  would drive v further past the limit).
* :func:`back_calculation` -- eps' = e + (u - v) / (ki T_t): the integral term
  ki eps is pulled back toward the value that puts v at the limit with time
  constant T_t (Astrom & Wittenmark).
* :func:`observer_polynomial` -- the book's digital scheme (Section 3.5) for a
  PI(D) law R(z^-1) v = S(z^-1) e with observer polynomial A0 = 1 - alpha z^-1:
  A0 v = S e + (A0 - R) u.  For the integral term ki eps this is
  eps_{k+1} = eps_k + T e_k + (1 - alpha)(u_k - v_k)/ki: alpha = 1 leaves the
  law unprotected, alpha = 0 is the deadbeat (velocity-form) compensation.

The continuous parameter of a scheme (the tracking time T_t, the pole alpha)
is a parameter of the wrapped law, not a constant of its code: the wrapper's
``params`` are :class:`BackCalculation` ``(gains, tracking_time)`` or
:class:`ObserverPolynomial` ``(gains, alpha)``, so T_t and alpha can be vmapped
and tuned like the gains.  Given only the wrapped law's gains, the wrapper
uses the value it was built with.

For PID computed torque the command is M(q)(... + ki eps) + N, so the
correction acts through M(q): the direction is right (M is positive definite),
the rate is scaled by M.
"""

from __future__ import annotations

import functools
from typing import Any

import jax.numpy as jnp

from jaxarm._pytree import check_interval, check_positive, pytree_dataclass
from jaxarm.controllers import Controller, resolve_params


@pytree_dataclass
class BackCalculation:
    """Parameters of a back-calculation wrapped law: the wrapped law's and T_t (s, > 0)."""

    gains: Any
    tracking_time: Any = 0.05

    def __post_init__(self):
        check_positive("tracking_time", self.tracking_time)


@pytree_dataclass
class ObserverPolynomial:
    """Parameters of an observer-polynomial wrapped law: the wrapped law's and alpha in [0, 1]."""

    gains: Any
    alpha: Any = 0.9

    def __post_init__(self):
        check_interval("alpha", self.alpha, 0.0, 1.0)


def _require_integrating(controller):
    if not controller.integrating:
        raise ValueError(
            f"anti-windup needs an integrating law (one with state eps); {controller.name!r} has none"
        )


def _safe_inverse(ki):
    ki = jnp.asarray(ki)
    nonzero = ki != 0
    return jnp.where(nonzero, 1.0 / jnp.where(nonzero, ki, 1.0), 0.0)


@functools.cache
def clamping(controller: Controller) -> Controller:
    _require_integrating(controller)

    def step(gains, state, plant, obs, ref, dt):
        v, new = controller.step(gains, state, plant, obs, ref, dt)
        e = ref.q - obs.q
        winding = (jnp.abs(v) >= obs.u_max) & (jnp.sign(e) == jnp.sign(v))
        return v, new._replace(eps=jnp.where(winding, state.eps, new.eps))

    return Controller(controller.init, step, f"{controller.name}+clamping", integrating=True,
                      params=controller.params, lift=controller.lift, loop_model=controller.loop_model)


def _correcting(controller, kind, name, value, gain_fn, suffix):
    """A wrapper whose integrator is corrected by gain_fn(dt, p) (u - v) / ki, p its own parameter."""

    def step(params, state, plant, obs, ref, dt):
        gains = params.gains
        v, new = controller.step(gains, state, plant, obs, ref, dt)
        u = jnp.clip(v, -obs.u_max, obs.u_max)
        correction = gain_fn(dt, getattr(params, name)) * (u - v) * _safe_inverse(gains.ki)
        return v, new._replace(eps=new.eps + correction)

    return Controller(controller.init, step, f"{controller.name}+{suffix}", integrating=True,
                      params=kind(controller.params, value),
                      lift=lambda p: kind(resolve_params(controller, p), value), loop_model=controller.loop_model)


@functools.cache
def back_calculation(controller: Controller, tracking_time: float = 0.05) -> Controller:
    """Back-calculation with tracking time constant ``tracking_time`` (s, > 0), a parameter of the law
    (:class:`BackCalculation`); ``tracking_time`` here is its default."""
    _require_integrating(controller)
    check_positive("tracking_time", tracking_time)
    return _correcting(controller, BackCalculation, "tracking_time", tracking_time, lambda dt, tt: dt / tt,
                       f"back_calculation({tracking_time:g})")


@functools.cache
def observer_polynomial(controller: Controller, alpha: float = 0.9) -> Controller:
    """Observer-polynomial anti-windup, A0 = 1 - alpha z^-1, alpha in [0, 1], a parameter of the law
    (:class:`ObserverPolynomial`); ``alpha`` here is its default."""
    _require_integrating(controller)
    check_interval("alpha", alpha, 0.0, 1.0)
    return _correcting(controller, ObserverPolynomial, "alpha", alpha, lambda dt, a: 1.0 - a,
                       f"observer_polynomial({alpha:g})")


SCHEMES = {
    "none": lambda c, **kw: c,
    "clamping": lambda c, **kw: clamping(c),
    "back_calculation": lambda c, tracking_time=0.05, **kw: back_calculation(c, tracking_time),
    "observer_polynomial": lambda c, alpha=0.9, **kw: observer_polynomial(c, alpha),
}


def with_antiwindup(controller: Controller, scheme: str, **options) -> Controller:
    """Wrap ``controller`` in the named scheme (``none`` returns it unchanged)."""
    if scheme not in SCHEMES:
        raise ValueError(f"antiwindup must be one of {sorted(SCHEMES)} (got {scheme!r})")
    return SCHEMES[scheme](controller, **options)
