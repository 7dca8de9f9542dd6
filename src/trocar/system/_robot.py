"""One robot interface with CRTK names, without ROS; the backends implement a few hooks.

CRTK (collaborative-robotics/documentation, ``robot-motion/overview.rst``) names the commands by
what they control and how: ``measured_cp`` (the measured Cartesian pose), ``setpoint_cp`` (the pose
the robot is servoing to), ``servo_cp`` (a new setpoint, followed at once by the robot's own
low-level loop, for a caller that streams setpoints), ``move_cp`` (a goal the robot reaches by
itself, returning a handle with ``wait()`` and ``is_busy``), the joint-space ``measured_js`` /
``setpoint_js`` / ``servo_jp`` / ``move_jp``, ``operating_state`` with ``enable`` / ``disable`` /
``pause`` / ``resume``, and ``home`` / ``is_homed``. Values carry their time; 0 means invalid.
This module is that contract; the PyPI package named ``crtk`` is unrelated and not used.

Safety rules every backend obeys (tested by one conformance suite over all backends,
``tests/robot/test_conformance.py``):

- motion commands are accepted only when ENABLED and homed; otherwise :class:`RobotStateError`
  (naming the robot, the state and the fault), and nothing is sent;
- a pose or joint vector is validated before anything is sent (shape, finite, a rigid transform):
  :class:`~trocar.errors.ValidationError` naming the argument, and nothing changes;
- any error while reading or commanding (a lost OpenIGTLink peer, a Dynamixel bus failure) or a
  :meth:`Robot.fault` from a safety monitor puts the robot in FAULT and on hold (the backend's
  ``_hold``: hold the present pose, or torque off); ``disable()`` holds too;
- reading never raises for a lost peer: the robot goes to FAULT and the last value keeps its old
  timestamp, so a caller sees its age.

``move_*`` use the robot's own low-level loop as the trajectory generator (the simulated wrist's
PD loop with its speed limit, a Dynamixel's profile, the remote robot's controller): the goal is
sent once and the handle reports when the measurement is within the backend's tolerance of it.
A newer command supersedes a move (its handle stops being busy, ``succeeded`` False).
"""

from __future__ import annotations

import collections
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np

from trocar.errors import MissingExtraError
from trocar.geometry import check_array, check_positive, check_transform
from trocar.system._robot_values import (
    JointState,
    OperatingState,
    RobotCapabilityError,
    RobotError,
    RobotStateError,
    StampedPose,
)

__all__ = ["MoveHandle", "Robot", "check_pose"]


def check_pose(value, name: str = "T_world_tool") -> np.ndarray:
    """A finite 4x4 rigid transform (rotation orthonormal within 1e-6, det +1, last row 0 0 0 1)."""
    return check_transform(value, name, atol=1e-6)


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of ``R_a^T R_b`` (rad), from its trace, clipped against rounding."""
    c = (float(np.trace(R_a.T @ R_b)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


class MoveHandle:
    """The handle of a ``move_*`` (or ``home``): ``is_busy`` while the robot is on its way.

    A move stops being busy when the measurement is within tolerance of the goal (``succeeded``),
    or when it is aborted: the robot left ENABLED (disable, pause, fault) or a newer command
    superseded it (``succeeded`` False, ``aborted`` True).
    """

    def __init__(self, robot: Robot, generation: int, reached: Callable[[], bool] | None):
        self._robot, self._generation, self._reached = robot, generation, reached
        self._done = reached is None
        self.aborted = False

    @property
    def is_busy(self) -> bool:
        if self._done or self.aborted:
            return False
        r = self._robot
        r.update()
        if r._generation != self._generation or r._state is not OperatingState.ENABLED:
            self.aborted = True
            return False
        if self._reached():
            self._done = True
        return not self._done

    @property
    def succeeded(self) -> bool:
        return self._done and not self.aborted

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until not busy (or ``timeout_s`` on the robot's clock); True when the goal was reached."""
        r = self._robot
        deadline = None if timeout_s is None else r._clock() + check_positive(timeout_s, "timeout_s", allow_zero=True)
        while self.is_busy:
            if deadline is not None and r._clock() >= deadline:
                return False
            r._sleep(r.poll_s)
        return self.succeeded


class Robot(ABC):
    """A robot with CRTK-named commands. Subclasses implement the ``_`` hooks.

    Parameters
    ----------
    name : str
        What the robot is, for messages (``"sim"``, ``"igtl://host:port"``, ``"dxl:/dev/ttyUSB0"``).
    clock : callable() -> float, optional
        Time in s (default ``time.monotonic``); must be > 0 (0 is CRTK's invalid timestamp).
    sleep : callable(float), optional
        How :meth:`MoveHandle.wait` passes time (default ``time.sleep``; a test with a fake clock
        passes the clock's advance).
    poll_s : float
        Polling period of :meth:`MoveHandle.wait` (default 2 ms).
    position_tolerance_m, rotation_tolerance_rad : float
        When a ``move_cp`` has arrived (defaults 0.2 mm, 0.2 deg; assumptions).
    """

    joint_names: tuple[str, ...] = ()
    joint_units: tuple[str, ...] = ()

    def __init__(
        self,
        name: str,
        *,
        clock: Callable[[], float] | None = None,
        sleep: Callable[[float], None] | None = None,
        poll_s: float = 0.002,
        position_tolerance_m: float = 2e-4,
        rotation_tolerance_rad: float = math.radians(0.2),
    ):
        self.name = str(name)
        self._clock = clock if clock is not None else time.monotonic
        self._sleep = sleep if sleep is not None else time.sleep
        self.poll_s = check_positive(poll_s, "poll_s")
        self.position_tolerance_m = check_positive(position_tolerance_m, "position_tolerance_m")
        self.rotation_tolerance_rad = check_positive(rotation_tolerance_rad, "rotation_tolerance_rad")
        self._state = OperatingState.DISABLED
        self._fault_reason: str | None = None
        self._setpoint_cp = StampedPose.invalid()
        self._setpoint_js = JointState.invalid(len(self.joint_names))
        self._generation = 0
        self._move: MoveHandle | None = None
        self._closed = False
        self.events: collections.deque = collections.deque(maxlen=500)

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _refresh(self) -> None:
        """Take in new measurements; raise (any exception) when the robot is lost."""

    @abstractmethod
    def _measured_cp(self) -> StampedPose:
        """The latest measured pose (invalid if none)."""

    def _measured_js(self) -> JointState:
        raise RobotCapabilityError(f"{self.name} reports no joint state (measured_js)")

    @abstractmethod
    def _send_cp(self, T_world_tool: np.ndarray) -> None:
        """Send a Cartesian setpoint (validated); raise on failure."""

    def _send_jp(self, q: np.ndarray) -> None:
        raise RobotCapabilityError(f"{self.name} takes no joint commands (servo_jp)")

    @abstractmethod
    def _enable(self) -> None:
        """Power on and hold the present pose; raise if the robot cannot be enabled (then it stays off)."""

    @abstractmethod
    def _hold(self, kind: str) -> None:
        """``kind`` in {"disable", "pause", "fault"}: hold the present pose or switch torque off. Never raises."""

    def _home(self) -> None:
        """Find the home (blocking); the default backend is homed by construction."""

    @property
    def _homed(self) -> bool:
        return True

    def _reached_cp(self, T_goal: np.ndarray) -> bool:
        m = self._measured_cp()
        if not m.valid:
            return False
        d = float(np.linalg.norm(m.T_world_tool[:3, 3] - T_goal[:3, 3]))
        return (
            d <= self.position_tolerance_m
            and rotation_angle_rad(m.T_world_tool[:3, :3], T_goal[:3, :3]) <= self.rotation_tolerance_rad
        )

    def _reached_jp(self, q_goal: np.ndarray) -> bool:
        raise RobotCapabilityError(f"{self.name} takes no joint commands (move_jp)")

    def _close(self) -> None:
        pass

    # ------------------------------------------------------------------ state
    def _event(self, kind: str, text: str) -> None:
        self.events.append((self._clock(), kind, text))

    def _to_fault(self, reason: str) -> None:
        if self._state is not OperatingState.FAULT:
            self._event("fault", reason)
            self._fault_reason = reason  # the first cause is kept while in FAULT
        was = self._state
        self._state = OperatingState.FAULT
        self._generation += 1
        if was is not OperatingState.FAULT:
            try:
                self._hold("fault")
            except Exception as exc:  # noqa: BLE001 - _hold must not raise; if it does, say so and stay in FAULT
                self._event("hold_failed", f"{type(exc).__name__}: {exc}")

    def update(self) -> OperatingState:
        """Take in new measurements and apply the backend's watchdogs; returns the operating state.
        Every reading and command calls it; a loop that only commands should call it each tick."""
        if not self._closed:
            try:
                self._refresh()
            except Exception as exc:  # noqa: BLE001 - any failure of the link is a FAULT, with its reason
                self._to_fault(f"{self.name}: {exc}")
        return self._state

    @property
    def operating_state(self) -> OperatingState:
        """The operating state after an :meth:`update` (which reads the link and applies the watchdogs)."""
        return self.update()

    @property
    def last_state(self) -> OperatingState:
        """The operating state as the last :meth:`update` left it, without reading anything (a status line or a
        summary reads this; a control loop calls :meth:`update`)."""
        return self._state

    @property
    def last_measured_cp(self) -> StampedPose:
        """The measured pose as the last :meth:`update` left it, without reading the link (the state read of a
        diagram's :class:`~trocar.system.RobotStateSource`; :meth:`measured_cp` updates first)."""
        return self._measured_cp()

    @property
    def last_measured_js(self) -> JointState:
        """The measured joint state as the last :meth:`update` left it, without reading the link (invalid, of
        no joints, for a robot without joint feedback)."""
        if not self.joint_names:
            return JointState.invalid(0)
        try:
            return self._measured_js()
        except RobotCapabilityError:
            return JointState.invalid(len(self.joint_names))

    @property
    def fault_reason(self) -> str | None:
        """Why the robot is (or last was) in FAULT; None once re-enabled."""
        return self._fault_reason

    @property
    def is_homed(self) -> bool:
        return bool(self._homed)

    @property
    def is_busy(self) -> bool:
        """A ``move_*`` is under way."""
        return self._move is not None and self._move.is_busy

    def _describe(self) -> str:
        return self._state.value + (
            f" ({self._fault_reason})" if self._state is OperatingState.FAULT and self._fault_reason else ""
        )

    def _require(self, what: str, *states: OperatingState) -> None:
        if self._closed:
            raise RobotStateError(f"Expected {self.name} open for {what}, got a closed robot")
        if self._state not in states:
            raise RobotStateError(
                f"Expected {self.name} {' or '.join(s.value for s in states)} for {what}, got {self._describe()}"
            )

    def enable(self) -> None:
        """Power on and hold the present pose (DISABLED or FAULT -> ENABLED; from FAULT this
        acknowledges the fault). Raises :class:`RobotError` when the robot cannot be enabled."""
        self._require("enable", OperatingState.DISABLED, OperatingState.FAULT, OperatingState.ENABLED)
        if self._state is OperatingState.ENABLED:
            return
        self.update()
        try:
            self._enable()
            self._refresh()
        except MissingExtraError:
            raise  # nothing was powered: the one line naming the extra is the answer
        except Exception as exc:
            self._to_fault(f"{self.name}: enable failed: {exc}")
            raise RobotError(f"{self.name} could not be enabled: {exc}") from exc
        self._state = OperatingState.ENABLED
        self._fault_reason = None
        self._event("enabled", "")

    def disable(self) -> None:
        """Hold / torque off, and refuse motion commands until :meth:`enable` (any state -> DISABLED)."""
        if self._state is not OperatingState.DISABLED:
            self._generation += 1
            self._state = OperatingState.DISABLED
            try:
                self._hold("disable")
            except Exception as exc:  # noqa: BLE001
                self._event("hold_failed", f"{type(exc).__name__}: {exc}")
            self._event("disabled", "")

    def pause(self) -> None:
        """Hold the present pose and refuse motion commands until :meth:`resume` (ENABLED -> PAUSED)."""
        self._require("pause", OperatingState.ENABLED)
        self._generation += 1
        self._state = OperatingState.PAUSED
        self._hold("pause")
        self._event("paused", "")

    def resume(self) -> None:
        """PAUSED -> ENABLED (still holding until the next command)."""
        self._require("resume", OperatingState.PAUSED)
        self._state = OperatingState.ENABLED
        self._event("resumed", "")

    def fault(self, reason: str) -> None:
        """Put the robot in FAULT and on hold (a safety monitor's fault, a lost tracker)."""
        self._to_fault(str(reason))

    def home(self) -> MoveHandle:
        """Find the home (blocking here: homing is the robot's own procedure), then hold; returns a
        finished handle. Requires ENABLED; a failure is a FAULT and raises :class:`RobotError`."""
        self._require("home", OperatingState.ENABLED)
        self._generation += 1
        try:
            self._home()
            self._refresh()
        except Exception as exc:
            self._to_fault(f"{self.name}: homing failed: {exc}")
            raise RobotError(f"{self.name} homing failed: {exc}") from exc
        self._event("homed", "")
        return MoveHandle(self, self._generation, None)

    # ------------------------------------------------------------------ Cartesian
    def measured_cp(self) -> StampedPose:
        """The measured pose of the tool (wrist) frame in the world, with its time (0: invalid)."""
        self.update()
        return self._measured_cp()

    def setpoint_cp(self) -> StampedPose:
        """The pose the robot is servoing to, stamped when it was set (0: none)."""
        return self._setpoint_cp

    def _motion(self, what: str) -> None:
        self.update()
        self._require(what, OperatingState.ENABLED)
        if not self._homed:
            raise RobotStateError(f"Expected {self.name} homed for {what}, got is_homed False (call home() first)")

    def _command(self, what: str, send, value) -> None:
        try:
            send(value)
        except RobotCapabilityError:
            raise
        except Exception as exc:
            self._to_fault(f"{self.name}: {what} failed: {exc}")
            raise RobotError(f"{self.name}: {what} failed: {exc}") from exc
        self._generation += 1

    def servo_cp(self, T_world_tool) -> None:
        """A new Cartesian setpoint (4x4, m, world frame), followed at once by the robot's low-level loop."""
        T = check_pose(T_world_tool, "T_world_tool").copy()
        self._motion("servo_cp")
        self._command("servo_cp", self._send_cp, T)
        self._setpoint_cp = StampedPose(self._clock(), T)

    def move_cp(self, T_world_tool) -> MoveHandle:
        """Go to a Cartesian goal (4x4, m, world frame); the handle is busy until it is reached."""
        self.servo_cp(T_world_tool)
        goal = self._setpoint_cp.T_world_tool
        self._move = MoveHandle(self, self._generation, lambda: self._reached_cp(goal))
        return self._move

    # ------------------------------------------------------------------ joints
    def _check_q(self, q, name: str) -> np.ndarray:
        n = len(self.joint_names)
        if n == 0:
            raise RobotCapabilityError(f"{self.name} takes no joint commands ({name})")
        return check_array(q, name, (n,)).copy()

    def measured_js(self) -> JointState:
        """Measured joint positions (velocities, efforts) with their time (0: invalid)."""
        self.update()
        return self._measured_js()

    def setpoint_js(self) -> JointState:
        """The joint positions the robot is servoing to, stamped when set (0: none)."""
        return self._setpoint_js

    def servo_jp(self, q) -> None:
        """A new joint-position setpoint (shape ``(n_joints,)``, units ``joint_units``)."""
        q = self._check_q(q, "q")
        self._motion("servo_jp")
        self._command("servo_jp", self._send_jp, q)
        nan = np.full(len(q), np.nan)
        self._setpoint_js = JointState(self._clock(), q, nan, nan)

    def move_jp(self, q) -> MoveHandle:
        """Go to a joint goal; the handle is busy until it is reached."""
        self.servo_jp(q)
        goal = self._setpoint_js.position
        self._move = MoveHandle(self, self._generation, lambda: self._reached_jp(goal))
        return self._move

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Disable (hold / torque off) and release the link."""
        if self._closed:
            return
        self.disable()
        try:
            self._close()
        finally:
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self._describe()})"
