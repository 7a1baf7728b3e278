"""jaxarm: a differentiable, vectorised simulator of classical robot joint control.

Lewis, Dawson & Abdallah, *Robot Manipulator Control*, Section 3.4: the
two-link planar elbow arm, the motor model, the control laws of Table 3.4-1,
torque saturation and anti-windup, in pure JAX.
"""

from jaxarm.actuator import Actuator
from jaxarm.antiwindup import (
    BackCalculation, ObserverPolynomial, back_calculation, clamping, observer_polynomial, with_antiwindup,
)
from jaxarm.arm import RigidArm, TwoLinkArm
from jaxarm.plants import SerialArm, add_payload, from_dh, from_urdf, to_urdf
from jaxarm.controllers import (
    Controller,
    Gains,
    Observation,
    acceleration_feedforward,
    approximate_computed_torque,
    classical_pd,
    classical_pid,
    gains_of,
    modal_pd,
    modal_pid,
    pd_computed_torque,
    pd_gravity,
    pid_computed_torque,
    resolve_params,
)
from jaxarm.schedule import FourierBasis, Schedule, scheduled
from jaxarm.digital import DigitalPID, digital_pid, position_only
from jaxarm.laws import LAWS, get_law, register as register_law
from jaxarm.targets import gazebo_pid, mujoco_position, ros2_pid
from jaxarm.motor import JointModel, Motor, MotorDrivenArm, decoupled_joint_model
from jaxarm.actuator import saturate
from jaxarm.batch import batch_gains, evaluate_batch
from jaxarm.book import BOOK_X0, book_simulation
from jaxarm.rollout import evaluate, rollout
from jaxarm.simulation import Simulation, enable_float64
from jaxarm.summary import Summary, Trace
from jaxarm.sensors import Sensor
from jaxarm.summary import Accumulator, StepInfo
from jaxarm.trajectory import Quintic, Reference, SetPoint, Sinusoid

__version__ = "0.1.0"

__all__ = [
    "Accumulator",
    "Actuator",
    "Sensor",
    "StepInfo",
    "BackCalculation",
    "ObserverPolynomial",
    "back_calculation",
    "clamping",
    "observer_polynomial",
    "with_antiwindup",
    "RigidArm",
    "TwoLinkArm",
    "SerialArm",
    "add_payload",
    "from_dh",
    "from_urdf",
    "to_urdf",
    "LAWS",
    "Controller",
    "Gains",
    "Observation",
    "acceleration_feedforward",
    "approximate_computed_torque",
    "classical_pd",
    "classical_pid",
    "get_law",
    "register_law",
    "gains_of",
    "resolve_params",
    "pd_computed_torque",
    "pd_gravity",
    "pid_computed_torque",
    "modal_pd",
    "modal_pid",
    "FourierBasis",
    "Schedule",
    "scheduled",
    "DigitalPID",
    "digital_pid",
    "gazebo_pid",
    "mujoco_position",
    "ros2_pid",
    "position_only",
    "JointModel",
    "Motor",
    "MotorDrivenArm",
    "decoupled_joint_model",
    "Simulation",
    "Summary",
    "Trace",
    "batch_gains",
    "enable_float64",
    "evaluate",
    "evaluate_batch",
    "rollout",
    "saturate",
    "Quintic",
    "Reference",
    "SetPoint",
    "Sinusoid",
    "BOOK_X0",
    "book_simulation",
]
