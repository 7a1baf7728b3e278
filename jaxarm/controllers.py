"""Control laws of Table 3.4-1 behind one interface.

A controller is ``Controller(init, step)``, two pure functions:

    init(n_joints, dtype) -> state
    step(gains, state, plant, obs, ref, dt) -> (u, new_state)

``plant`` is the model the law may use (M, N, G, input gain), ``obs`` the
measured :class:`Observation`, ``ref`` the desired :class:`Reference` and
``dt`` the control period (the rollout holds ``u`` over it, zero-order hold).
``u`` is the commanded plant input: joint torque for a bare arm, armature
voltage for a :class:`~jaxarm.motor.MotorDrivenArm`.  Laws written in Table
3.4-1 as a torque tau are mapped through the plant's input gain b (u = tau/b).
Integrating laws keep the integrator state ``eps`` (epsilon' = e), advanced by
forward Euler once per control period: eps_{k+1} = eps_k + dt e_k.

``gains`` is the law's parameter pytree: each law declares its default,
``Controller.params`` (:class:`Gains` for the laws of Table 3.4-1, where each
of kp, kv, ki is a scalar for all joints or a per-joint vector; a wrapper such
as back-calculation anti-windup adds its own continuous parameters around the
wrapped law's, so they can be vmapped and tuned like the gains).  Batching,
vmapping and the tuner work from that pytree, not from names; a wrapped law
also takes its inner law's parameters (``Controller.lift`` fills in the
wrapper's own from the values it was built with), and :func:`gains_of` finds
the :class:`Gains` inside any of them for the analysis.  Saturation is not a law: the rollout clips ``u`` at the
actuator limits; anti-windup wrappers live in :mod:`jaxarm.antiwindup`.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp

from jaxarm._pytree import check_finite, check_number, pytree_dataclass

__all__ = [
    "Controller",
    "Gains",
    "Observation",
    "PIDState",
    "acceleration_feedforward",
    "approximate_computed_torque",
    "classical_pd",
    "classical_pid",
    "pd_computed_torque",
    "pd_gravity",
    "pid_computed_torque",
    "modal_pd",
    "modal_pid",
    "gains_of",
    "resolve_params",
]


LOOP_MODELS = ("independent", "computed_torque")
"""The linear-loop models the sampled-loop analysis has (:func:`jaxarm.analysis.loop_margins`):
``independent``, per-joint PD/PID on the arm's own inertia (the decoupled joint (3.4-53) at each
configuration); ``computed_torque``, PD/PID on the unit-inertia loop the law makes (3.4-39)."""


class Controller(NamedTuple):
    init: Callable
    step: Callable
    name: str = "controller"
    integrating: bool = False
    params: Any = None  # the default parameter pytree the step takes (None: any pytree)
    lift: Optional[Callable] = None  # a wrapper's: the wrapped law's parameters -> these
    loop_model: Optional[str] = None  # one of LOOP_MODELS, or None: no linear-loop model (margins not available)
    # (params, T) -> the Gains of the classical PID (3.4-59) its linear loop equals, where they differ
    # from the law's own (a law that integrates before its output: kp + ki T); None: gains_of(params)
    loop_gains: Optional[Callable] = None
    # a gain schedule's (jaxarm.schedule.scheduled): (params, qs (..., n)) -> the Gains (..., n) at those
    # configurations, which the analysis closes each frozen loop with; None: the gains do not vary
    gains_at: Optional[Callable] = None
    basis: Any = None  # a gain schedule's basis (jaxarm.schedule.FourierBasis)


def _same_structure(a, b) -> bool:
    return jax.tree.structure(a) == jax.tree.structure(b)


def resolve_params(controller: Controller, params):
    """``params`` as ``controller.step`` takes them: a pytree of the structure of ``controller.params``,
    or (for a wrapper) one its ``lift`` completes.  TypeError naming the expected type otherwise."""
    template = controller.params
    if template is None or _same_structure(params, template):
        return params
    if controller.lift is not None:
        try:
            return controller.lift(params)
        except TypeError:
            pass
    raise TypeError(f"gains must be a jaxarm {type(template).__name__} (the parameters of law {controller.name!r}, "
                    f"e.g. {template!r}) (got {type(params).__name__})")


def gains_of(params):
    """The :class:`Gains` inside a parameter pytree (itself if it is one); None if it holds none."""
    if isinstance(params, Gains):
        return params
    found = [x for x in jax.tree.leaves(params, is_leaf=lambda x: isinstance(x, Gains)) if isinstance(x, Gains)]
    return found[0] if found else None


class Observation(NamedTuple):
    """What a law measures at a sample: time, joint angles and rates, and the actuator limit."""

    t: Any
    q: Any
    qdot: Any
    u_max: Any


class PIDState(NamedTuple):
    eps: Any  # integral of the tracking error, (3.4-59)


@pytree_dataclass
class Gains:
    """PD/PID gains; each a scalar (every joint) or a per-joint vector."""

    kp: Any = 100.0
    kv: Any = 20.0
    ki: Any = 0.0

    def __post_init__(self):
        for k in ("kp", "kv", "ki"):
            check_number(f"gains.{k}", getattr(self, k))
            check_finite(f"gains.{k}", getattr(self, k))

    @classmethod
    def critical(cls, wn, ki=0.0):
        """Critically damped PD gains kp = wn^2, kv = 2 wn (Example 3.4-4, eq. 2)."""
        wn = jnp.asarray(wn)
        return cls(kp=wn**2, kv=2 * wn, ki=ki)


def _no_state(n, dtype):
    return ()


def _pid_state(n, dtype):
    return PIDState(eps=jnp.zeros(n, dtype))


def _errors(obs, ref):
    return ref.q - obs.q, ref.qdot - obs.qdot


def _pd_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    return gains.kv * edot + gains.kp * e, state  # (3.4-54); Table 3.4-1, classical PD


def _pid_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    u = gains.kv * edot + gains.kp * e + gains.ki * state.eps  # (3.4-59); Table 3.4-1, classical PID
    return u, PIDState(eps=state.eps + dt * e)


def _pd_gravity_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    tau = gains.kv * edot + gains.kp * e + plant.gravity(obs.q)  # Table 3.4-1, PD-gravity
    return tau / plant.input_gain(), state


def _feedforward_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    u = gains.kv * edot + gains.kp * e + plant.nominal_inertia() * ref.qddot  # (3.4-58)
    return u, state


def _computed_torque(M_hat, N_hat, plant, obs, ref, outer):
    tau = M_hat(plant, obs.q) @ (ref.qddot + outer) + N_hat(plant, obs.q, obs.qdot, ref)
    return tau / plant.input_gain()


def _exact_M(plant, q):
    return plant.mass_matrix(q)


def _exact_N(plant, q, qdot, ref):
    return plant.nonlinear(q, qdot)


def _ct_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    # Table 3.4-1, PD computed torque: tau = M(q)(qdd_d + Kv e' + Kp e) + N(q, q')
    return _computed_torque(_exact_M, _exact_N, plant, obs, ref, gains.kv * edot + gains.kp * e), state


def _pid_ct_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    outer = gains.kv * edot + gains.kp * e + gains.ki * state.eps
    # Table 3.4-1, PID computed torque
    return _computed_torque(_exact_M, _exact_N, plant, obs, ref, outer), PIDState(eps=state.eps + dt * e)


def _modal_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    # modal PD(-gravity): Kp(q) = M(q) diag(wn^2), Kv(q) = M(q) diag(2 zeta wn), here kp = wn^2 and
    # kv = 2 zeta wn per joint: tau = M(q) (Kv e' + Kp e) + G(q).  Linearised (gravity compensated,
    # Coriolis dropped) M q'' = M (kv e' + kp e): each joint the unit-inertia loop of (3.4-39)
    tau = plant.mass_matrix(obs.q) @ (gains.kv * edot + gains.kp * e) + plant.gravity(obs.q)
    return tau / plant.input_gain(), state


def _modal_pid_step(gains, state, plant, obs, ref, dt):
    e, edot = _errors(obs, ref)
    outer = gains.kv * edot + gains.kp * e + gains.ki * state.eps  # (3.4-59) on the unit-inertia loop
    tau = plant.mass_matrix(obs.q) @ outer + plant.gravity(obs.q)
    return tau / plant.input_gain(), PIDState(eps=state.eps + dt * e)


classical_pd = Controller(_no_state, _pd_step, "classical_pd", params=Gains(), loop_model="independent")
classical_pid = Controller(_pid_state, _pid_step, "classical_pid", integrating=True, params=Gains(),
                           loop_model="independent")
pd_gravity = Controller(_no_state, _pd_gravity_step, "pd_gravity", params=Gains(), loop_model="independent")
acceleration_feedforward = Controller(_no_state, _feedforward_step, "acceleration_feedforward", params=Gains(),
                                      loop_model="independent")
pd_computed_torque = Controller(_no_state, _ct_step, "pd_computed_torque", params=Gains(),
                                loop_model="computed_torque")
pid_computed_torque = Controller(_pid_state, _pid_ct_step, "pid_computed_torque", integrating=True, params=Gains(),
                                 loop_model="computed_torque")
# the modal (inertia-scaled) form: a full-matrix gain M(q) diag(.), whose linear loop is the unit-inertia
# loop of computed torque (its torque reaches the arm through M(q): SampledArm.torque_map)
modal_pd = Controller(_no_state, _modal_step, "modal_pd", params=Gains(), loop_model="computed_torque")
modal_pid = Controller(_pid_state, _modal_pid_step, "modal_pid", integrating=True, params=Gains(),
                       loop_model="computed_torque")


def identity_mass(plant, q):
    """M_hat = I of (3.4-50)."""
    return jnp.eye(plant.n_joints, dtype=q.dtype)


def minus_desired_acceleration(plant, q, qdot, ref):
    """N_hat = -qdd_d of (3.4-50): with M_hat = I it reduces the law to independent joint PD."""
    return -ref.qddot


@functools.cache
def approximate_computed_torque(M_hat: Callable = identity_mass, N_hat: Callable = minus_desired_acceleration):
    """Approximate computed torque tau = M_hat (qdd_d - u) + N_hat, u = -(Kv e' + Kp e) (3.4-43).

    ``M_hat(plant, q)`` and ``N_hat(plant, q, qdot, ref)`` are the estimates.
    The defaults are the choice (3.4-50), which gives independent joint PD
    control tau = Kv e' + Kp e (3.4-51).  Passing the plant's own
    ``mass_matrix`` and ``nonlinear`` gives exact computed torque.
    """

    def step(gains, state, plant, obs, ref, dt):
        e, edot = _errors(obs, ref)
        return _computed_torque(M_hat, N_hat, plant, obs, ref, gains.kv * edot + gains.kp * e), state

    # with the defaults the loop is independent joint PD (3.4-51); another estimate M_hat makes the
    # loop M^-1 M_hat, which the linear-loop analysis does not model
    model = "independent" if M_hat is identity_mass and N_hat is minus_desired_acceleration else None
    return Controller(_no_state, step, "approximate_computed_torque", params=Gains(), loop_model=model)
