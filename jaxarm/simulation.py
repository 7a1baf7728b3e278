"""The simulation description: :class:`Simulation` (everything but the law's parameters that
defines a rollout), its checks, the dtype handling, and the checks of the law's parameters."""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxarm._pytree import (
    check_finite, check_number, check_period, check_positive, check_scalar, check_shape, pytree_dataclass,
)
from jaxarm.actuator import SATURATIONS, Actuator
from jaxarm.arm import RigidArm, TwoLinkArm
from jaxarm.controllers import Controller, Gains, resolve_params
from jaxarm.sensors import Sensor
from jaxarm.summary import Accumulator
from jaxarm.trajectory import Sinusoid


@pytree_dataclass(
    static=("controller", "dt", "duration", "control_period", "saturation", "disturbance_fn", "dtype",
            "accumulators")
)
class Simulation:
    """Everything but the gains that defines a rollout.

    controller      a :class:`~jaxarm.controllers.Controller`
    plant           arm (or motor-driven arm) simulated and seen by model-based laws
    trajectory      desired motion, ``trajectory(t) -> Reference``
    x0              initial (q, q') as a length-2n vector; ``None`` starts on the trajectory
    dt              RK4 step of the plant (s), > 0
    duration        horizon (s), a whole number of control periods
    control_period  sample period T of the law (s), a whole multiple of dt; ``None`` = dt
    u_max           actuator limit |u| <= u_max per joint (inf = none)
    saturation      ``"hard"`` clip, ``"smooth"`` (differentiable) or ``"surrogate"`` (the clip's values
                    with the smooth derivative), see :func:`saturate`
    sensor          what the law measures (:class:`~jaxarm.sensors.Sensor`; default ideal)
    actuator        rate limit and lag after the clip (:class:`~jaxarm.actuator.Actuator`; default none)
    key             ``jax.random`` key of the sensor noise (default ``PRNGKey(0)``); vmappable
    tau_d           constant disturbance torque tau_d (Table 3.4-1), per joint
    disturbance_fn  optional ``t -> tau_d(t)`` added to ``tau_d``
    cost_window     (t_start, t_end) over which error terms of the Summary accumulate
    state_bound     divergence threshold on |q| (rad) and |q'| (rad/s)
    chatter_jump    a jump of the applied input larger than this counts as chatter
                    (per joint; default ``None`` = half the limit, so none without a limit)
    accumulators    extra statistics, ``{name: Accumulator}``, returned in ``summary.extra``
    dtype           ``"float32"`` or ``"float64"`` (needs ``jaxarm.enable_float64()``)
    """

    controller: Controller
    plant: Any = TwoLinkArm()
    trajectory: Any = Sinusoid()
    x0: Any = None
    dt: float = 1e-3
    duration: float = 10.0
    control_period: Optional[float] = None
    u_max: Any = math.inf
    saturation: str = "hard"
    sensor: Sensor = Sensor()
    actuator: Actuator = Actuator()
    key: Any = None
    tau_d: Any = 0.0
    disturbance_fn: Optional[Callable] = None
    cost_window: Any = (0.0, math.inf)
    state_bound: float = 1e3
    chatter_jump: Any = None
    accumulators: Any = ()
    dtype: str = "float32"

    def __post_init__(self):
        if not isinstance(self.controller, Controller):
            raise TypeError(f"controller must be a jaxarm Controller (got {type(self.controller).__name__})")
        if not isinstance(self.plant, RigidArm):
            raise TypeError(f"plant must be a jaxarm RigidArm (got {type(self.plant).__name__})")
        if not callable(self.trajectory) or not hasattr(self.trajectory, "n_joints"):
            raise TypeError("trajectory must be callable as trajectory(t) -> Reference and have n_joints "
                            f"(got {type(self.trajectory).__name__})")
        for name in ("dt", "duration", "state_bound") + (() if self.control_period is None else ("control_period",)):
            check_scalar(name, getattr(self, name))
        check_positive("dt", self.dt)
        check_positive("duration", self.duration)
        period = self.dt if self.control_period is None else self.control_period
        check_positive("control_period", period)
        check_period("control_period", period, self.dt)
        check_period("duration", self.duration, period)
        n = self.plant.n_joints
        if self.trajectory.n_joints not in (1, n):
            raise ValueError(f"trajectory must have {n} joints (got {self.trajectory.n_joints})")
        if self.x0 is not None:
            check_finite("x0", self.x0)
            if np.shape(self.x0) != (2 * n,):
                raise ValueError(f"x0 must have shape ({2 * n},) = (q, qdot) (got {np.shape(self.x0)})")
        check_shape("u_max", self.u_max, n)
        if not isinstance(self.u_max, jax.core.Tracer) and not np.all(np.asarray(self.u_max) > 0):
            raise ValueError(f"u_max must be in (0, inf] (got {np.asarray(self.u_max).tolist()})")
        if self.saturation not in SATURATIONS:
            raise ValueError(f"saturation must be one of {SATURATIONS} (got {self.saturation!r})")
        if not isinstance(self.sensor, Sensor):
            raise TypeError(f"sensor must be a jaxarm Sensor (got {type(self.sensor).__name__})")
        self.sensor.check_joints(n)
        if not isinstance(self.actuator, Actuator):
            raise TypeError(f"actuator must be a jaxarm Actuator (got {type(self.actuator).__name__})")
        self.actuator.check_joints(n)
        check_shape("tau_d", self.tau_d, n)
        check_finite("tau_d", self.tau_d)
        if np.shape(self.cost_window) != (2,):
            raise ValueError("cost_window must be a pair (t_start, t_end)")
        check_number("cost_window", self.cost_window)
        w0, w1 = (float(w) for w in np.asarray(self.cost_window, float))
        first = math.ceil(w0 / self.dt - 1e-9) if math.isfinite(w0) else math.inf  # first step in the window
        if not (0.0 <= w0 < w1) or first >= self.steps or first * self.dt >= w1:
            raise ValueError(f"cost_window must satisfy 0 <= t_start < t_end and hold at least one step of the "
                             f"horizon [0, {self.duration:g}) (got {tuple(np.asarray(self.cost_window).tolist())})")
        check_positive("state_bound", self.state_bound)
        if self.chatter_jump is not None:
            check_shape("chatter_jump", self.chatter_jump, n)
            check_positive("chatter_jump", self.chatter_jump)
        accs = dict(self.accumulators)
        for name, a in accs.items():
            if not isinstance(name, str) or not isinstance(a, Accumulator):
                raise TypeError(f"accumulators must map names to jaxarm Accumulators (got {name!r}: {type(a).__name__})")
        object.__setattr__(self, "accumulators", tuple(sorted(accs.items())))
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64' (got {self.dtype!r})")
        if self.dtype == "float64" and not jax.config.jax_enable_x64:
            raise ValueError("dtype='float64' needs 64-bit JAX: call jaxarm.enable_float64() first")

    @property
    def period(self) -> float:
        return self.dt if self.control_period is None else self.control_period

    @property
    def substeps(self) -> int:
        return int(round(self.period / self.dt))

    @property
    def samples(self) -> int:
        return int(round(self.duration / self.period))

    @property
    def steps(self) -> int:
        return self.samples * self.substeps


def enable_float64():
    """Turn on 64-bit JAX so that ``Simulation(dtype="float64")`` can run."""
    jax.config.update("jax_enable_x64", True)


def _cast(tree, dtype):
    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) or jnp.issubdtype(x.dtype, jnp.integer) else x

    return jax.tree.map(cast, tree)


def check_params(params, n):
    """Every Gains inside the parameter pytree has per-joint shapes; every leaf is a finite number."""
    for g in jax.tree.leaves(params, is_leaf=lambda x: isinstance(x, Gains)):
        if isinstance(g, Gains):
            for k in ("kp", "kv", "ki"):
                check_shape(f"gains.{k}", getattr(g, k), n)
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        name = "gains" + jax.tree_util.keystr(path)
        check_number(name, leaf)
        check_finite(name, leaf)


def validated(sim, gains, check=True):
    """The parameters as the law takes them (:func:`~jaxarm.controllers.resolve_params`), checked."""
    if not isinstance(sim, Simulation):
        raise TypeError(f"sim must be a jaxarm Simulation (got {type(sim).__name__})")
    params = resolve_params(sim.controller, gains)
    if check:
        check_params(params, sim.plant.n_joints)
    return params
