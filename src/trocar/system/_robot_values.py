"""The values a robot reports and takes, named as in CRTK: operating states, stamped poses, joint states, wrenches
and twists.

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

from trocar._contract import NAN3, Record
from trocar.errors import TrocarError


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
    """The backend does not offer this command (e.g. ``servo_jp`` on a robot seen only as a pose over OpenIGTLink,
    ``measured_cf`` on a robot without a force sensor). The message names the robot, its backend and the command;
    :attr:`Robot.capabilities` lists what a backend offers, so a caller can check before it starts."""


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
        rad/s or m/s; N*m or N (the backend's ``joint_effort_units``: A for a Dynamixel's current). NaN where not
        measured. A ``servo_jf`` setpoint (``setpoint_js``) holds the efforts, its positions NaN.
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


@dataclass(frozen=True)
class StampedWrench(Record):
    """A wrench with its time (CRTK ``measured_cf`` / ``setpoint_cf``: ``geometry_msgs/WrenchStamped``).

    t_s : float
        Time the wrench describes, s on the robot's clock; **0 means invalid** (then the wrench is NaN).
    force_world_n : ndarray, shape (3,), N
        The force, components in trocar's world frame.
    torque_world_nm : ndarray, shape (3,), N*m
        The torque about the sensor's origin (the handle, for a handle force/torque sensor), components in the
        world frame.

    The wrench a sensor measures is the one applied to it (an operator pushing the handle along +x gives
    ``force_world_n[0] > 0``).
    """

    t_s: float
    force_world_n: np.ndarray
    torque_world_nm: np.ndarray

    @classmethod
    def invalid(cls) -> StampedWrench:
        return cls(0.0, NAN3, NAN3)

    @property
    def valid(self) -> bool:
        return self.t_s != 0.0 and math.isfinite(self.t_s)

    @property
    def wrench(self) -> np.ndarray:
        """``(fx, fy, fz, tx, ty, tz)``, N and N*m, world frame (the order of CRTK's ``Wrench`` and of the wire)."""
        return np.concatenate([self.force_world_n, self.torque_world_nm])


@dataclass(frozen=True)
class StampedTwist(Record):
    """A Cartesian velocity with its time (CRTK ``servo_cv`` / ``setpoint_cv``: ``geometry_msgs/TwistStamped``).

    t_s : float
        Time it was set, s on the robot's clock; **0 means invalid** (none set yet).
    v_world_m_s : ndarray, shape (3,), m/s
        Linear velocity of the tool (wrist) frame's origin, world frame.
    omega_world_rad_s : ndarray, shape (3,), rad/s
        Angular velocity of the tool frame, world frame.
    """

    t_s: float
    v_world_m_s: np.ndarray
    omega_world_rad_s: np.ndarray

    @classmethod
    def invalid(cls) -> StampedTwist:
        return cls(0.0, NAN3, NAN3)

    @property
    def valid(self) -> bool:
        return self.t_s != 0.0 and math.isfinite(self.t_s)

    @property
    def twist(self) -> np.ndarray:
        """``(vx, vy, vz, wx, wy, wz)``, m/s and rad/s, world frame (the order of CRTK's ``Twist`` and of the wire)."""
        return np.concatenate([self.v_world_m_s, self.omega_world_rad_s])


#: The effort unit of a joint of each position unit (``Robot.joint_units``): a torque for a revolute joint, a force
#: for a prismatic one.
EFFORT_UNITS = {"rad": "N*m", "m": "N"}
