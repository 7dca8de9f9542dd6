"""One robot interface with CRTK names, without ROS, and its backends.

- :class:`Robot`: ``measured_cp``, ``setpoint_cp``, ``servo_cp``, ``move_cp`` (a :class:`MoveHandle`
  with ``wait()`` / ``is_busy``), ``measured_js``, ``setpoint_js``, ``servo_jp``, ``move_jp``,
  ``operating_state`` (:class:`OperatingState`: DISABLED / ENABLED / PAUSED / FAULT), ``enable``,
  ``disable``, ``pause``, ``resume``, ``fault``, ``home``, ``is_homed``; values stamped
  (:class:`StampedPose`, :class:`JointState`; timestamp 0 means invalid).
- Backends: :class:`SimulatedWristRobot` (the bench's PD wrist on a clock), :class:`IgtlRobot`
  (a robot behind an OpenIGTLink server), :class:`DynamixelRobot` (a chain of MX-106 joints,
  Cartesian commands through a kinematics object, e.g. :data:`trocar.robot.kinematics.EXAMPLE_ARM`).
- :func:`open_robot`: ``"sim"``, ``"igtl://HOST:PORT"``, ``"dxl:/dev/ttyUSB0"`` -> a backend.

See ``docs/live.md`` (Robot interface, Safety). The PyPI package named ``crtk`` is unrelated.
"""

from trocar.robot._dxl_robot import DynamixelRobot
from trocar.robot._igtl_robot import IgtlRobot
from trocar.robot._interface import MoveHandle, Robot, check_pose
from trocar.robot._open import open_robot
from trocar.robot._sim_wrist import SimulatedWristRobot
from trocar.robot._values import (
    JointState,
    OperatingState,
    RobotCapabilityError,
    RobotError,
    RobotStateError,
    StampedPose,
)

__all__ = [
    "DynamixelRobot",
    "IgtlRobot",
    "JointState",
    "MoveHandle",
    "OperatingState",
    "Robot",
    "RobotCapabilityError",
    "RobotError",
    "RobotStateError",
    "SimulatedWristRobot",
    "StampedPose",
    "check_pose",
    "open_robot",
]
