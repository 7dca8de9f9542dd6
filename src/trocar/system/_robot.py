"""One robot interface with CRTK names, without ROS; the backends implement a few hooks.

CRTK (collaborative-robotics/documentation, ``robot-motion/overview.rst``) names the commands by
what they control and how: ``measured_cp`` (the measured Cartesian pose), ``setpoint_cp`` (the pose
the robot is servoing to), ``servo_cp`` (a new setpoint, followed at once by the robot's own
low-level loop, for a caller that streams setpoints), ``move_cp`` (a goal the robot reaches by
itself, returning a handle with ``wait()`` and ``is_busy``), the joint-space ``measured_js`` /
``setpoint_js`` / ``servo_jp`` / ``move_jp``, ``operating_state`` with ``enable`` / ``disable`` /
``pause`` / ``resume``, and ``home`` / ``is_homed``. The last letter says what is controlled: ``p`` a position,
``v`` a velocity (``servo_cv``: a twist), ``f`` an effort (``measured_cf`` / ``servo_cf``: a wrench; ``servo_jf``:
joint torques or forces). Values carry their time; 0 means invalid. This module is that contract; the PyPI
package named ``crtk`` is unrelated and not used.

Not every robot offers every command: :attr:`Robot.capabilities` lists the ones a backend offers (a cooperative
arm with a handle sensor: ``measured_cf`` and ``servo_cv``; a haptic device: ``measured_js`` and ``servo_jf``),
and every other raises :class:`RobotCapabilityError` naming the robot, its backend and the command: nothing is
ever silently dropped.

Safety rules every backend obeys (tested by one conformance suite over all backends,
``tests/robot/test_conformance.py``):

- motion commands are accepted only when ENABLED and homed; otherwise :class:`RobotStateError`
  (naming the robot, the state and the fault), and nothing is sent;
- a command the backend does not offer raises :class:`RobotCapabilityError` before anything else is checked;
- a pose, twist, wrench or joint vector is validated before anything is sent (shape, finite, a rigid transform):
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
    EFFORT_UNITS,
    JointState,
    OperatingState,
    RobotCapabilityError,
    RobotError,
    RobotStateError,
    StampedPose,
    StampedTwist,
    StampedWrench,
)

#: The CRTK commands a backend may or may not offer, the hook that provides each, and what it needs (for the
#: message of :class:`RobotCapabilityError`). The state commands (``enable``, ``disable``, ``pause``, ``resume``,
#: ``home``, ``operating_state``) every backend offers.
COMMAND_HOOKS: dict[str, tuple[str, str]] = {
    "measured_cp": ("_measured_cp", "a measured Cartesian pose"),
    "servo_cp": ("_send_cp", "Cartesian position commands"),
    "move_cp": ("_send_cp", "Cartesian position commands"),
    "measured_js": ("_measured_js", "joint feedback"),
    "servo_jp": ("_send_jp", "joint position commands"),
    "move_jp": ("_send_jp", "joint position commands"),
    "servo_jf": ("_send_jf", "joint effort commands"),
    "measured_cf": ("_measured_cf", "a force/torque sensor"),
    "servo_cf": ("_send_cf", "Cartesian force commands"),
    "servo_cv": ("_send_cv", "Cartesian velocity commands"),
}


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
    #: The unit of each joint's effort (``servo_jf``, ``measured_js().effort``); by default ``N*m`` for a revolute
    #: joint (``rad``) and ``N`` for a prismatic one (``m``).
    joint_effort_units: tuple[str, ...] = ()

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
        if not self.joint_effort_units:
            self.joint_effort_units = tuple(EFFORT_UNITS.get(u, "") for u in self.joint_units)
        self._state = OperatingState.DISABLED
        self._fault_reason: str | None = None
        self._setpoint_cp = StampedPose.invalid()
        self._setpoint_js = JointState.invalid(len(self.joint_names))
        self._setpoint_cv = StampedTwist.invalid()
        self._setpoint_cf = StampedWrench.invalid()
        self._generation = 0
        self._move: MoveHandle | None = None
        self._closed = False
        self.events: collections.deque = collections.deque(maxlen=500)

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _refresh(self) -> None:
        """Take in new measurements; raise (any exception) when the robot is lost."""

    def _measured_cp(self) -> StampedPose:
        """The latest measured pose (invalid if none)."""
        raise self._lacks("measured_cp")

    def _measured_js(self) -> JointState:
        """The latest measured joint state (invalid if none)."""
        raise self._lacks("measured_js")

    def _measured_cf(self) -> StampedWrench:
        """The latest measured wrench (invalid if none)."""
        raise self._lacks("measured_cf")

    def _send_cp(self, T_world_tool: np.ndarray) -> None:
        """Send a Cartesian setpoint (validated); raise on failure."""
        raise self._lacks("servo_cp")

    def _send_jp(self, q: np.ndarray) -> None:
        """Send a joint-position setpoint (validated); raise on failure."""
        raise self._lacks("servo_jp")

    def _send_jf(self, effort: np.ndarray) -> None:
        """Send a joint-effort setpoint (validated; ``joint_effort_units``); raise on failure."""
        raise self._lacks("servo_jf")

    def _send_cv(self, v_world_m_s: np.ndarray, omega_world_rad_s: np.ndarray) -> None:
        """Send a Cartesian velocity setpoint (validated; world frame); raise on failure."""
        raise self._lacks("servo_cv")

    def _send_cf(self, force_world_n: np.ndarray, torque_world_nm: np.ndarray) -> None:
        """Send a Cartesian wrench setpoint (validated; world frame); raise on failure."""
        raise self._lacks("servo_cf")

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
        raise self._lacks("move_jp")

    def _close(self) -> None:
        pass

    # ------------------------------------------------------------------ capabilities
    @property
    def capabilities(self) -> frozenset[str]:
        """The CRTK commands of :data:`COMMAND_HOOKS` this robot offers: those whose hook its backend implements
        (a backend whose offer depends on its configuration narrows this; the offer is fixed when the robot is
        made, and read once). Any other raises :class:`RobotCapabilityError`."""
        cls = type(self)
        return frozenset(c for c, (hook, _) in COMMAND_HOOKS.items() if getattr(cls, hook) is not getattr(Robot, hook))

    def _capability_hint(self, command: str) -> str:
        """What would give this robot ``command`` (a configuration option), for the message of
        :class:`RobotCapabilityError`; empty when nothing would."""
        return ""

    def _lacks(self, command: str) -> RobotCapabilityError:
        """The error for a command this robot does not offer (raised by the caller)."""
        need = COMMAND_HOOKS.get(command, ("", command))[1]
        offers = ", ".join(sorted(self.capabilities)) or "none"
        hint = self._capability_hint(command)
        return RobotCapabilityError(
            f"{self.name} ({type(self).__name__}) offers no {command} (it needs {need}"
            f"{': ' + hint if hint else ''}); it offers {offers} "
            f"(check robot.capabilities before starting a loop that needs {command})"
        )

    def _has(self, command: str) -> bool:
        caps = self.__dict__.get("_capabilities_seen")  # a backend's offer is fixed when it is made: ask once
        if caps is None:
            caps = self._capabilities_seen = self.capabilities
        return command in caps

    def _offers(self, command: str) -> None:
        if not self._has(command):
            raise self._lacks(command)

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
        diagram's :class:`~trocar.system.RobotStateSource`; :meth:`measured_cp` updates first); invalid for a
        robot that measures no pose."""
        if not self._has("measured_cp"):
            return StampedPose.invalid()
        return self._measured_cp()

    @property
    def last_measured_js(self) -> JointState:
        """The measured joint state as the last :meth:`update` left it, without reading the link (invalid, of
        no joints, for a robot without joint feedback)."""
        if not self.joint_names:
            return JointState.invalid(0)
        if not self._has("measured_js"):
            return JointState.invalid(len(self.joint_names))
        try:
            return self._measured_js()
        except RobotCapabilityError:
            return JointState.invalid(len(self.joint_names))

    @property
    def last_measured_cf(self) -> StampedWrench:
        """The measured wrench as the last :meth:`update` left it, without reading the link; invalid for a robot
        without a force/torque sensor."""
        if not self._has("measured_cf"):
            return StampedWrench.invalid()
        return self._measured_cf()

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
        self._offers("measured_cp")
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

    def _command(self, what: str, send, *values) -> None:
        try:
            send(*values)
        except RobotCapabilityError:
            raise
        except Exception as exc:
            self._to_fault(f"{self.name}: {what} failed: {exc}")
            raise RobotError(f"{self.name}: {what} failed: {exc}") from exc
        self._generation += 1

    def servo_cp(self, T_world_tool) -> None:
        """A new Cartesian setpoint (4x4, m, world frame), followed at once by the robot's low-level loop."""
        self._offers("servo_cp")
        T = check_pose(T_world_tool, "T_world_tool").copy()
        self._motion("servo_cp")
        self._command("servo_cp", self._send_cp, T)
        self._setpoint_cp = StampedPose(self._clock(), T)

    def move_cp(self, T_world_tool) -> MoveHandle:
        """Go to a Cartesian goal (4x4, m, world frame); the handle is busy until it is reached."""
        self._offers("move_cp")
        self.servo_cp(T_world_tool)
        goal = self._setpoint_cp.T_world_tool
        self._move = MoveHandle(self, self._generation, lambda: self._reached_cp(goal))
        return self._move

    def servo_cv(self, v_world_m_s, omega_world_rad_s=(0.0, 0.0, 0.0)) -> None:
        """A new Cartesian velocity setpoint (CRTK ``servo_cv``, a twist): the tool (wrist) frame's linear velocity
        ``v_world_m_s`` (m/s) and angular velocity ``omega_world_rad_s`` (rad/s), world frame, followed by the
        robot's low-level loop until the next command (an admittance arm's command; Hager et al. IV-A).

        A robot behind a link must stop when the commands stop (its own command timeout); ``disable``, ``pause``
        and a fault send a zero twist and hold."""
        self._offers("servo_cv")
        v = check_array(v_world_m_s, "v_world_m_s", (3,)).copy()
        w = check_array(omega_world_rad_s, "omega_world_rad_s", (3,)).copy()
        self._motion("servo_cv")
        self._command("servo_cv", self._send_cv, v, w)
        self._setpoint_cv = StampedTwist(self._clock(), v, w)

    def setpoint_cv(self) -> StampedTwist:
        """The last Cartesian velocity commanded, stamped when it was set (0: none)."""
        return self._setpoint_cv

    # ------------------------------------------------------------------ forces
    def measured_cf(self) -> StampedWrench:
        """The measured wrench (CRTK ``measured_cf``): force (N) and torque about the sensor's origin (N*m), world
        frame, with its time (0: invalid). For a handle force/torque sensor, the operator's push on the handle,
        as the sensor reports it (a bias included: taring it is the caller's business)."""
        self._offers("measured_cf")
        self.update()
        return self._measured_cf()

    def servo_cf(self, force_world_n, torque_world_nm=(0.0, 0.0, 0.0)) -> None:
        """A new Cartesian wrench setpoint (CRTK ``servo_cf``): the force (N) and torque (N*m) the robot applies at
        its tool frame, world frame (a haptic device rendering a wall). ``disable``, ``pause`` and a fault send a
        zero wrench."""
        self._offers("servo_cf")
        f = check_array(force_world_n, "force_world_n", (3,)).copy()
        tq = check_array(torque_world_nm, "torque_world_nm", (3,)).copy()
        self._motion("servo_cf")
        self._command("servo_cf", self._send_cf, f, tq)
        self._setpoint_cf = StampedWrench(self._clock(), f, tq)

    def setpoint_cf(self) -> StampedWrench:
        """The last wrench commanded with :meth:`servo_cf`, stamped when it was set (0: none)."""
        return self._setpoint_cf

    # ------------------------------------------------------------------ joints
    def _check_q(self, q, name: str) -> np.ndarray:
        n = len(self.joint_names)
        if n == 0:
            raise RobotCapabilityError(f"{self.name} takes no joint commands ({name})")
        return check_array(q, name, (n,)).copy()

    def measured_js(self) -> JointState:
        """Measured joint positions (velocities, efforts) with their time (0: invalid); units ``joint_units`` (and
        their rates), efforts ``joint_effort_units``; NaN where not measured."""
        self._offers("measured_js")
        self.update()
        return self._measured_js()

    def setpoint_js(self) -> JointState:
        """The joint positions the robot is servoing to, stamped when set (0: none)."""
        return self._setpoint_js

    def servo_jp(self, q) -> None:
        """A new joint-position setpoint (shape ``(n_joints,)``, units ``joint_units``)."""
        self._offers("servo_jp")
        q = self._check_q(q, "q")
        self._motion("servo_jp")
        self._command("servo_jp", self._send_jp, q)
        nan = np.full(len(q), np.nan)
        self._setpoint_js = JointState(self._clock(), q, nan, nan)

    def servo_jf(self, effort) -> None:
        """A new joint-effort setpoint (CRTK ``servo_jf``): shape ``(n_joints,)``, ``joint_effort_units`` (N*m for a
        revolute joint, N for a prismatic one), applied by the robot's drives until the next command (a haptic
        device rendering a wall: Sec. 2.4 of the haptic interface paper). ``setpoint_js()`` then holds the effort
        (its positions NaN). ``disable``, ``pause`` and a fault send zero efforts."""
        self._offers("servo_jf")
        tau = self._check_q(effort, "effort")
        self._motion("servo_jf")
        self._command("servo_jf", self._send_jf, tau)
        nan = np.full(len(tau), np.nan)
        self._setpoint_js = JointState(self._clock(), nan, nan, tau)

    def move_jp(self, q) -> MoveHandle:
        """Go to a joint goal; the handle is busy until it is reached."""
        self._offers("move_jp")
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
