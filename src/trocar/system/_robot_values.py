"""The values a robot reports, named as in CRTK: operating states, stamped poses, joint states.

CRTK (collaborative-robotics/documentation, ``robot-motion/overview.rst``, ``operating-state.rst``)
stamps every value with the time it describes; a timestamp of 0 means *invalid* (no value yet, or
the value could not be read). Here the time is on the robot object's clock (``time.monotonic()``
unless one is injected) in seconds, so a timestamp can be compared with any other sample on that
clock to tell its age.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import Record
from trocar.errors import TrocarError

__all__ = ["JointState", "OperatingState", "RobotCapabilityError", "RobotError", "RobotStateError", "StampedPose"]


class OperatingState(str, enum.Enum):
    """CRTK operating states (``operating-state.rst``).

    - ``DISABLED``: not powered (Dynamixel: torque off) or holding without accepting motion commands;
    - ``ENABLED``: accepts ``servo_*`` / ``move_*`` (once homed);
    - ``PAUSED``: holding, motion commands refused until ``resume()``;
    - ``FAULT``: an error (lost peer, bus failure, a safety monitor's fault) put the robot on hold /
      torque off; ``enable()`` acknowledges the fault and re-enables once the cause is gone.
    """

    DISABLED = "DISABLED"
    ENABLED = "ENABLED"
    PAUSED = "PAUSED"
    FAULT = "FAULT"


class RobotError(TrocarError, RuntimeError):
    """A robot could not do what was asked (the message names the robot and why)."""


class RobotStateError(RobotError):
    """A command is not allowed in the robot's operating state (e.g. ``servo_cp`` while DISABLED)."""


class RobotCapabilityError(RobotError, NotImplementedError):
    """The backend does not offer this command (e.g. ``servo_jp`` on a robot seen only as a pose over OpenIGTLink)."""


_NAN_POSE = np.full((4, 4), np.nan)
_NAN_POSE.flags.writeable = False


@dataclass(frozen=True)
class StampedPose(Record):
    """A Cartesian pose with its time (CRTK ``measured_cp`` / ``setpoint_cp``).

    t_s : float
        Time the pose describes, s on the robot's clock; **0 means invalid** (then the pose is NaN).
    T_world_tool : ndarray, shape (4, 4), m
        The tool (wrist) frame in trocar's world frame.
    """

    t_s: float
    T_world_tool: np.ndarray

    @classmethod
    def invalid(cls) -> StampedPose:
        return cls(0.0, _NAN_POSE)

    @property
    def valid(self) -> bool:
        return self.t_s != 0.0 and math.isfinite(self.t_s)

    @property
    def p_world(self) -> np.ndarray:
        """The translation (m, world frame)."""
        return self.T_world_tool[:3, 3]


@dataclass(frozen=True)
class JointState(Record):
    """Joint positions (and velocities, efforts where measured) with their time (CRTK ``measured_js``).

    t_s : float
        Time of the measurement, s on the robot's clock; **0 means invalid**.
    position : ndarray, shape (n,)
        rad for revolute joints, m for prismatic ones (the backend's ``joint_units`` says which).
    velocity, effort : ndarray, shape (n,)
        rad/s or m/s; N*m or N (A for a Dynamixel's current). NaN where not measured.
    """

    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    @classmethod
    def invalid(cls, n: int) -> JointState:
        nan = np.full(n, np.nan)
        return cls(0.0, nan, nan, nan)

    @property
    def valid(self) -> bool:
        return self.t_s != 0.0 and math.isfinite(self.t_s)
