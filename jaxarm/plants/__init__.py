"""Plants beyond the book's closed-form arm: any serial chain (:mod:`~jaxarm.plants.serial`), built
from Denavit-Hartenberg tables (:mod:`~jaxarm.plants.dh`) or URDF files (:mod:`~jaxarm.plants.urdf`), and written
as URDF or as MuJoCo models (:mod:`~jaxarm.plants.mjcf`)."""

from jaxarm.plants.dh import from_dh
from jaxarm.plants.mjcf import to_mjcf
from jaxarm.plants.serial import JOINT_TYPES, STANDARD_GRAVITY, SerialArm, add_payload, joint_names
from jaxarm.plants.urdf import from_urdf, matrix_rpy, rpy_matrix, to_urdf, urdf_effort_limits, urdf_joint_limits

__all__ = ["JOINT_TYPES", "STANDARD_GRAVITY", "SerialArm", "add_payload", "joint_names", "from_dh", "from_urdf",
           "matrix_rpy", "rpy_matrix", "to_mjcf", "to_urdf", "urdf_effort_limits", "urdf_joint_limits"]
