"""The live bench: trocar's diagrams on the wall clock against devices, and a simulated bench to test them.

- :mod:`trocar.bench.live` (``trocar live``): Beasley & Howe's tip controller behind the forbidden-region
  fixture and the safety monitor, one outer-loop update per tracker sample, commanding a robot through
  the CRTK-named interface; run directory with the executor's timing and every update.
- :mod:`trocar.bench.bench_sim` (``trocar bench-sim``): the flexion bench as a separate real-time process
  that speaks only OpenIGTLink (tracker samples out, ``servo_cp`` in, the truth on its own device).
- :func:`open_robot`: ``"sim"``, ``"igtl://HOST:PORT"``, ``"dxl:/dev/ttyUSB0"`` -> a robot backend.

The robot interface (:class:`Robot`: ``measured_cp``, ``setpoint_cp``, ``servo_cp``, ``move_cp`` (a
:class:`MoveHandle` with ``wait()`` / ``is_busy``), ``measured_js``, ``servo_jp``, ``operating_state``
(:class:`OperatingState`: DISABLED / ENABLED / PAUSED / FAULT), ``enable``, ``disable``, ``home``,
``is_homed``; stamped values, timestamp 0 meaning invalid) is defined in :mod:`trocar.system`; its
backends live with their I/O: :class:`SimulatedWristRobot` (:mod:`trocar.sim.robot`, the bench's PD
wrist on a clock), :class:`IgtlRobot` (:mod:`trocar.io.igtl`, a robot behind an OpenIGTLink server),
:class:`DynamixelRobot` (:mod:`trocar.hardware.dxl_robot`, a chain of MX-106 joints, Cartesian commands
through a kinematics object such as :data:`trocar.hardware.kinematics.EXAMPLE_ARM`). All are
re-exported here. See ``docs/live.md``. The PyPI package named ``crtk`` is unrelated.
"""

from trocar.bench._open import open_robot
from trocar.hardware.dxl_robot import DynamixelRobot
from trocar.io.igtl._robot import IgtlRobot
from trocar.sim.robot import SimulatedWristRobot
from trocar.system import (
    JointState,
    MoveHandle,
    OperatingState,
    Robot,
    RobotCapabilityError,
    RobotError,
    RobotStateError,
    StampedPose,
    check_pose,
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
