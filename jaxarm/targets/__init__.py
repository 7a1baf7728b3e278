"""The discrete laws that controllers outside jaxarm run, as jaxarm laws the tuner tunes directly.

Gains tuned for one discrete law and run in another are not the tuned controller: each target's
law here is transcribed from that controller's source, so that tuning it and exporting it
(:mod:`tuning.export`) mean the same controller.
"""

from jaxarm.targets.gazebo import gazebo_pid
from jaxarm.targets.mujoco import mujoco_position
from jaxarm.targets.ros2_control import CONTROL_TOOLBOX, STRATEGIES, ros2_pid

__all__ = ["CONTROL_TOOLBOX", "STRATEGIES", "gazebo_pid", "mujoco_position", "ros2_pid"]
