"""The registry of control laws by name (what the tuner's ``law`` key and the experiments name).

It sits above the law modules: it imports :mod:`jaxarm.controllers`, :mod:`jaxarm.digital`
and :mod:`jaxarm.targets`, and none imports it back.  A law of one's own reaches the
tuner by :func:`register`; whether its margins can be computed is what it declares in
``Controller.loop_model``, not its name.
"""

from __future__ import annotations

from typing import Callable, Union

from jaxarm.controllers import (
    Controller, acceleration_feedforward, classical_pd, classical_pid, modal_pd, modal_pid, pd_computed_torque,
    pd_gravity, pid_computed_torque,
)
from jaxarm.digital import digital_pid
from jaxarm.targets import gazebo_pid, mujoco_position, ros2_pid

LAWS = {
    c.name: c
    for c in (
        classical_pd,
        classical_pid,
        pd_gravity,
        acceleration_feedforward,
        pd_computed_torque,
        pid_computed_torque,
        modal_pd,
        modal_pid,
        digital_pid(),
        ros2_pid(),  # the exported controllers' own laws (jaxarm.targets)
        mujoco_position(),
        gazebo_pid(),
    )
}


def register(name: str, law: Union[Controller, Callable[[], Controller]], *, replace: bool = False) -> Controller:
    """Make ``law`` (a :class:`Controller`, or a factory called once with no arguments) known by ``name``.

    Returns the registered Controller.  A name already taken is refused unless ``replace``.
    The tuner then takes ``law = name`` like a bundled law: its parameters must hold
    :class:`~jaxarm.controllers.Gains`, and its ``loop_model`` says whether the margins apply.
    """
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"name must be a non-empty string (got {name!r})")
    if name in LAWS and not replace:
        raise ValueError(f"law {name!r} is registered already (pass replace=True to replace it)")
    controller = law if isinstance(law, Controller) else law()
    if not isinstance(controller, Controller):
        raise TypeError(f"law must be a jaxarm Controller or a function returning one (got {type(controller).__name__})")
    LAWS[name] = controller
    return controller


def get_law(name: str) -> Controller:
    """Look a law up by name; raises ValueError listing the known names."""
    if name not in LAWS:
        raise ValueError(f"law must be one of {sorted(LAWS)} (got {name!r})")
    return LAWS[name]
