"""The arm a tuning run simulates: the book's two-link arm, a bundled arm, or a URDF file.

``arm`` in the configuration is ``"two_link"`` (the book's closed form,
Example 3.2-2, with the ``m1 m2 a1 a2 g`` keys), the name of a bundled model
(:data:`jaxarm.models.BUNDLED`: ``puma560``, ``panda``), or the path of a URDF
file of a serial chain.  Each arm brings the defaults of the keys whose book
values have no meaning for another arm: the pose the motion is centred on, the
phase pattern, the torque limits (where the model publishes them), and where a
run starts.  :func:`defaults` gives them; the configuration uses them for keys
the user did not set.
"""

from __future__ import annotations

import functools
import math
import os
import warnings

from jaxarm import BOOK_X0


BOOK = "two_link"

# Poses the sinusoid is centred on (rad): away from singularities and joint limits.
HOME = {
    # Corke's "nominal" PUMA pose qn (arm out in front, elbow up, wrist bent): Robotics Toolbox mdl_puma560
    "puma560": (0.0, math.pi / 4, math.pi, 0.0, math.pi / 4, 0.0),
    # Franka's "ready" pose
    "panda": (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4),
}
# Published joint torque limits (N m): Franka Emika, "Robot and interface specifications" (tau_max).
# Corke & Armstrong-Helouvry's PUMA table gives none: its runs are unlimited unless u_max is set.
EFFORT = {"panda": (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)}

# keys whose defaults depend on the arm
ARM_KEYS = ("amplitude", "phase", "offset", "target", "x0", "u_max", "tau_d", "fv")

BOOK_DEFAULTS = {
    "amplitude": [0.1, 0.1],  # the book's sinusoid, rad
    "phase": [0.0, math.pi / 2],
    "offset": [0.0, 0.0],
    "target": [0.5, 0.5],
    "x0": list(BOOK_X0),  # the book's initial error on joint 1
    "u_max": [35.0, 35.0],
    "tau_d": [0.0, 0.0],
    "fv": [0.0, 0.0],
}


def is_urdf(arm: str) -> bool:
    return isinstance(arm, str) and arm.lower().endswith(".urdf")


def check_name(arm) -> None:
    """ValueError unless ``arm`` is the book's arm, a bundled name or an existing URDF file."""
    from jaxarm.models import BUNDLED

    if not isinstance(arm, str) or not arm:
        raise ValueError(f"arm must be one of {list(BUNDLED)} or the path of a .urdf file (got {arm!r})")
    if is_urdf(arm):
        if not os.path.isfile(arm):
            raise ValueError(f"arm: the URDF file {arm!r} does not exist")
        return
    if arm not in BUNDLED:
        raise ValueError(f"arm must be one of {list(BUNDLED)} or the path of a .urdf file (got {arm!r})")


@functools.lru_cache(maxsize=16)
def _load(arm: str, tip: str, stamp):
    from jaxarm import models
    from jaxarm.plants import from_urdf

    if is_urdf(arm):
        return from_urdf(arm, tip=tip or None)
    with warnings.catch_warnings():  # the PUMA table's oddities are documented in jaxarm.models
        warnings.simplefilter("ignore")
        return models.bundled(arm)


def load(arm: str, tip: str = ""):
    """The :class:`jaxarm.SerialArm` of a bundled name or URDF path (cached; a changed file is read again).
    ``tip``: a URDF's link that ends the chain (its frame is the tool frame, where a payload sits)."""
    check_name(arm)
    if tip and not is_urdf(arm):
        raise ValueError(f"tip applies to a URDF arm only (got tip {tip!r} with arm {arm!r})")
    stamp = os.stat(arm).st_mtime_ns if is_urdf(arm) else None
    return _load(arm, tip, stamp)


def n_joints(arm: str, tip: str = "") -> int:
    return 2 if arm == BOOK else load(arm, tip).n_joints


@functools.lru_cache(maxsize=16)
def _effort(path: str, tip: str, stamp):
    from jaxarm.plants import urdf_effort_limits

    vals = urdf_effort_limits(path, tip=tip or None)
    return None if any(v is None for v in vals) else tuple(vals)


def _urdf_effort(path: str, tip: str = ""):
    """The chain's <limit effort> per joint, or None when any joint has none (cached as :func:`load` is)."""
    return _effort(path, tip, os.stat(path).st_mtime_ns)


def defaults(arm: str, tip: str = "") -> dict:
    """The default of every key of :data:`ARM_KEYS` for ``arm``."""
    if arm == BOOK:
        return {k: list(v) for k, v in BOOK_DEFAULTS.items()}
    n = n_joints(arm, tip)
    home = list(HOME.get(arm, (0.0,) * n))
    effort = EFFORT.get(arm) or (_urdf_effort(arm, tip) if is_urdf(arm) else None)
    return {
        "amplitude": [0.1],
        "phase": [(j % 2) * math.pi / 2 for j in range(n)],  # the book's pattern: neighbours a quarter period apart
        "offset": home,
        "target": [h + 0.2 for h in home],
        "x0": [],  # start on the trajectory
        "u_max": list(effort) if effort else [math.inf],
        "tau_d": [0.0],
        "fv": [],  # the model's own friction
    }


def scaled(arm, mass_scale: float):
    """``arm`` with every link's mass and inertia times ``mass_scale``."""
    import dataclasses

    import jax.numpy as jnp

    if mass_scale == 1.0:
        return arm
    return dataclasses.replace(arm, mass=jnp.asarray(arm.mass) * mass_scale,
                               inertia=jnp.asarray(arm.inertia) * mass_scale)
