"""Identification of an arm from logs of its runs (:mod:`~jaxarm.identify.logs`), in parameters that stay
physically consistent (:mod:`~jaxarm.identify.model`), by multiple shooting through the rollout
(:mod:`~jaxarm.identify.fit`), from the inverse-dynamics guess (:mod:`~jaxarm.identify.guess`), with what the
data determine and their standard errors (:mod:`~jaxarm.identify.uncertainty`)."""

from jaxarm.identify.fit import Fit, identify, zero_phase_rate
from jaxarm.identify.logs import TORQUE_CHANNELS, Log, read_log
from jaxarm.identify.model import JOINT_KEYS, LINK_KEYS, Spec

__all__ = ["Fit", "JOINT_KEYS", "LINK_KEYS", "Log", "Spec", "TORQUE_CHANNELS", "identify", "read_log",
           "zero_phase_rate"]
