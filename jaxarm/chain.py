"""Compatibility: the serial-chain arm and its file formats now live in :mod:`jaxarm.plants`
(``plants.serial``, ``plants.dh``, ``plants.urdf``); this module re-exports them for a release."""
# ruff: noqa: F401
# pyflakes: the names below are this module's interface

from jaxarm.linalg import cholesky_solve  # noqa: F401
from jaxarm.plants.dh import from_dh  # noqa: F401
from jaxarm.plants.serial import JOINT_TYPES, STANDARD_GRAVITY, SerialArm, add_payload  # noqa: F401
from jaxarm.plants.urdf import from_urdf, matrix_rpy, rpy_matrix, to_urdf, urdf_effort_limits  # noqa: F401
