"""The robot as blocks of a diagram: its state in (:class:`RobotStateSource`: ``measured_cp``, ``measured_js``,
the operating state), its setpoints out (:class:`RobotCommandSink`: ``servo_cp``; :class:`RobotJointCommandSink`:
``servo_jp``), over any :class:`~trocar.system.Robot` backend (simulated wrist, OpenIGTLink,
Dynamixel).

They are the plant side of a loop on the wall clock (Drake's hardware interface blocks): the same tip-control
chain that drives the simulated wrist's PD plant in a study drives these in ``trocar live``. Neither reads the
robot's link: the loop's I/O edge calls :meth:`Robot.update` (which reads it and applies the backend's
watchdogs) before it delivers a tracker update, and the source reads :attr:`Robot.last_measured_cp`, a read
without side effects. The sink's ``servo_cp`` is the one command a step sends.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from trocar._contract import EVENT, NAN3, LeafSystem, Record
from trocar.control.safety import SafetyState
from trocar.errors import ValidationError
from trocar.system._robot import Robot
from trocar.system._robot_values import OperatingState, RobotError

_NO_JOINTS = np.zeros(0)
_NO_JOINTS.flags.writeable = False


@dataclass(frozen=True)
class RobotReadRequest(Record):
    """When the robot's state is wanted: the time (s, executor clock) of the update that asks for it, and
    optionally the time the wrist should be aligned with (``t_align_s``, s, executor clock: the tip sample's
    measurement time; NaN, the default: no alignment)."""

    t_request_s: float
    t_align_s: float = math.nan


@dataclass(frozen=True)
class RobotStateOutputs(Record):
    """The robot's last valid measured wrist (CRTK ``measured_cp``; m, world) and its time (s, executor clock),
    and its last valid joint positions (CRTK ``measured_js``; the backend's ``joint_units``) with theirs.

    ``p_wrist_aligned_world`` is the wrist at the request's ``t_align_s`` (:class:`RobotStateSource`'s rule;
    ``p_wrist_world`` when there is nothing to align), ``wrist_alignment_s`` the span it was moved over
    (``t_align_s - t_wrist_s``, s: > 0 extrapolated forward, < 0 interpolated back; 0 when not aligned).

    ``p_wrist_world`` is NaN and ``t_wrist_s`` ``-inf`` until the robot has reported a valid pose;
    ``sample_times_s`` is ``(t_wrist_s,)``, the time the safety monitor's watchdog checks; ``q_joints`` has one
    element per joint of the robot (none for a robot without joint feedback; NaN until the first valid state)
    and ``t_joints_s`` its time; ``operating_state`` the robot's state as its last update left it.
    """

    p_wrist_world: np.ndarray
    t_wrist_s: float
    sample_times_s: tuple
    operating_state: OperatingState
    q_joints: np.ndarray
    t_joints_s: float
    p_wrist_aligned_world: np.ndarray = field(default_factory=lambda: NAN3)
    wrist_alignment_s: float = 0.0


class RobotStateSource(LeafSystem):
    """The robot's measured wrist (and joints) as a block, read (without side effects) each time an update asks
    for it (:attr:`Robot.last_measured_cp`, :attr:`Robot.last_measured_js`).

    Event-driven: stepped once per new ``t_request_s`` (connect a tracker's receive time to it, so the wrist is
    read for each tracker update). An invalid ``measured_cp`` keeps the last valid one with its old time (its age
    is the safety monitor's and the controller's watchdogs' business).

    Wrist alignment (``p_wrist_aligned_world``): the wrist at the request's ``t_align_s`` (connect the tip
    sample's time to it, so eq. (1) and the flexion fit see the wrist and the tip of one instant) from the last
    valid ``measured_cp`` samples, without waiting for a later one. The rule: linear interpolation between the
    two samples that bracket ``t_align_s``; after the newest, linear extrapolation along the two newest
    samples' velocity over at most ``max_extrapolation_s`` (beyond it the wrist is held at that limit); before
    the oldest kept, the oldest. Nothing to align (``t_align_s`` NaN, fewer than two samples, or
    ``max_extrapolation_s == 0``): ``p_wrist_world``.

    Parameters
    ----------
    robot : trocar.system.Robot
    to_time_s : callable ``(t_robot_s) -> t_s``
        The robot's time stamps (``StampedPose.t_s``, ``time.monotonic()`` seconds for trocar's backends) on the
        executor's clock (:meth:`~trocar.system.RealTimeExecutor.to_time`); arithmetic, no clock read.
    max_extrapolation_s : float
        Longest span (s) the aligned wrist is extrapolated past the newest sample; 0 disables the alignment.
        Default 0.020 (about three 144 Hz tracker periods, inside the 30 ms watchdogs).
    history : int
        Valid wrist samples kept for the alignment (>= 2).

    Notes
    -----
    Contract: the request's time only triggers the read, so a NaN ``t_request_s`` changes nothing (declared
    ``ignore``); a NaN ``t_align_s`` means no alignment (``fallback``: the outputs stay finite);
    ``reset()`` forgets the last valid wrist and the history.
    """

    Inputs = RobotReadRequest
    Outputs = RobotStateOutputs
    on_nan = {"*": "ignore", "t_align_s": "fallback"}
    rate_hz = EVENT

    def __init__(
        self, robot: Robot, to_time_s: Callable[[float], float], *, max_extrapolation_s: float = 0.020, history: int = 4
    ):
        if not isinstance(robot, Robot):
            raise ValidationError(f"Expected robot a trocar.system.Robot, got {type(robot).__name__}")
        if not callable(to_time_s):
            raise ValidationError(f"Expected to_time_s a callable (t_robot_s) -> t_s, got {to_time_s!r}")
        if not (math.isfinite(max_extrapolation_s) and max_extrapolation_s >= 0.0):
            raise ValidationError(f"Expected max_extrapolation_s >= 0 (s), got {max_extrapolation_s!r}")
        if int(history) != history or history < 2:
            raise ValidationError(f"Expected history an integer >= 2, got {history!r}")
        self.robot, self.to_time_s = robot, to_time_s
        self.max_extrapolation_s, self.history = float(max_extrapolation_s), int(history)
        self.reset()

    def reset(self) -> None:
        self._last = self.initial_output()
        self._times: list[float] = []
        self._points: list[np.ndarray] = []

    def _remember(self, t_w: float, p: np.ndarray) -> None:
        if self._times and t_w <= self._times[-1]:
            return  # not a newer sample
        self._times.append(t_w)
        self._points.append(p)
        if len(self._times) > self.history:
            del self._times[0], self._points[0]

    def _aligned(self, t_align: float) -> tuple[np.ndarray, float]:
        """The wrist at ``t_align`` by the class docstring's rule, and the span moved over (s)."""
        ts, ps = self._times, self._points
        if not math.isfinite(t_align) or len(ts) < 2 or self.max_extrapolation_s == 0.0:
            return self._last.p_wrist_world, 0.0
        if t_align >= ts[-1]:
            span = min(t_align - ts[-1], self.max_extrapolation_s)
            p = ps[-1] + (ps[-1] - ps[-2]) * (span / (ts[-1] - ts[-2]))
            return p, span
        if t_align <= ts[0]:
            return ps[0], ts[0] - ts[-1]
        k = next(i for i in range(len(ts) - 1, 0, -1) if ts[i - 1] <= t_align)
        f = (t_align - ts[k - 1]) / (ts[k] - ts[k - 1])
        return ps[k - 1] + f * (ps[k] - ps[k - 1]), t_align - ts[-1]

    def initial_output(self) -> RobotStateOutputs:
        n = len(self.robot.joint_names)
        q = np.full(n, np.nan) if n else _NO_JOINTS
        return RobotStateOutputs(NAN3, -math.inf, (-math.inf,), OperatingState.DISABLED, q, -math.inf, NAN3, 0.0)

    def step(self, t: float, inputs: RobotReadRequest) -> RobotStateOutputs:
        robot, last = self.robot, self._last
        m = robot.last_measured_cp
        p, t_w, times = last.p_wrist_world, last.t_wrist_s, last.sample_times_s
        if m.valid:
            t_w = float(self.to_time_s(m.t_s))
            p, times = m.p_world, (t_w,)
            self._remember(t_w, p)
        q, t_q = last.q_joints, last.t_joints_s
        if q.size:
            js = robot.last_measured_js
            if js.valid:
                q, t_q = js.position, float(self.to_time_s(js.t_s))
        if m.valid or t_q != last.t_joints_s or robot.last_state is not last.operating_state:
            self._last = RobotStateOutputs(p, t_w, times, robot.last_state, q, t_q, p, 0.0)
        t_align = inputs.t_align_s
        if math.isfinite(t_align) and len(self._times) >= 2:
            p_a, span = self._aligned(t_align)
            return dataclasses.replace(self._last, p_wrist_aligned_world=p_a, wrist_alignment_s=span)
        return self._last


@dataclass(frozen=True)
class RobotCommandInputs(Record):
    """The safety monitor's verdict and setpoint (m, world) for this update
    (:class:`~trocar.control.safety.SafetyOutputs`' fields)."""

    state: SafetyState
    p_wrist_setpoint_world: np.ndarray
    event: str
    message: str


@dataclass(frozen=True)
class ServoReport(Record):
    """What the command sink did (counts since the start; times s, executor clock).

    ``sent`` / ``failed``: ``servo_cp`` commands sent and refused by the robot; ``t_sent_s``: when the last one
    was sent (``-inf``: none); ``fault_reason``: why the sink put the robot in FAULT (``""``: it did not;
    kept until :meth:`RobotCommandSink.reset`), e.g. ``"safety monitor: ..."`` or ``"robot: ..."``.
    """

    sent: int
    failed: int
    t_sent_s: float
    fault_reason: str


class RobotCommandSink(LeafSystem):
    """Sends the safety monitor's setpoint to the robot (CRTK ``servo_cp``: the wrist's translation, identity
    rotation), once per update, while the robot is ENABLED.

    A safety monitor's FAULT (its ``"fault"`` event) puts the robot in FAULT (:meth:`Robot.fault`: the backend
    holds, or for a Dynamixel chain switches the torque off) and sends nothing. A command the backend refuses
    (:class:`~trocar.system.RobotError`) has put the robot in FAULT itself; a setpoint the robot's pose check
    refuses (non-finite: the safety monitor never sends one) is not sent and leaves the robot where it is. Either
    is counted in ``failed`` and named in :attr:`ServoReport.fault_reason`, which the supervisor reads to end the
    run or wait for an acknowledgement.

    Parameters
    ----------
    robot : trocar.system.Robot
    now_s : callable ``() -> t_s``
        The executor's time now (:meth:`~trocar.system.RealTimeExecutor.now`), stamped on each command sent
        (for the receipt-to-command latency: the wall-clock executor's clock, not a clock this block reads).

    Notes
    -----
    Contract: a non-finite setpoint is not sent (counted in ``failed``, named in ``fault_reason``: the
    declared fallback); ``reset()`` zeroes the counts and forgets the fault.
    """

    Inputs = RobotCommandInputs
    Outputs = ServoReport
    on_nan = "fallback"
    rate_hz = EVENT

    def __init__(self, robot: Robot, now_s: Callable[[], float]):
        if not isinstance(robot, Robot):
            raise ValidationError(f"Expected robot a trocar.system.Robot, got {type(robot).__name__}")
        if not callable(now_s):
            raise ValidationError(f"Expected now_s a callable () -> t_s, got {now_s!r}")
        self.robot, self.now_s = robot, now_s
        self._T = np.eye(4)
        self.reset()

    def reset(self) -> None:
        self._report = ServoReport(0, 0, -math.inf, "")

    def initial_output(self) -> ServoReport:
        return ServoReport(0, 0, -math.inf, "")

    def acknowledge(self) -> None:
        """Forget the fault (after the operator acknowledged it and the robot was re-enabled); counts kept."""
        r = self._report
        self._report = ServoReport(r.sent, r.failed, r.t_sent_s, "")

    def step(self, t: float, inputs: RobotCommandInputs) -> ServoReport:
        r = self._report
        if inputs.state is SafetyState.FAULT:
            if inputs.event == "fault":  # the monitor's transition into FAULT: the robot holds now
                reason = f"safety monitor: {inputs.message}"
                self.robot.fault(reason)
                self._report = ServoReport(r.sent, r.failed, r.t_sent_s, r.fault_reason or reason)
            return self._report
        robot = self.robot
        if robot.last_state is not OperatingState.ENABLED:
            return r
        T = self._T
        T[:3, 3] = inputs.p_wrist_setpoint_world
        try:
            robot.servo_cp(T)
        except (RobotError, ValidationError) as exc:  # a RobotError faulted the robot; a refused pose sent nothing
            self._report = ServoReport(r.sent, r.failed + 1, r.t_sent_s, r.fault_reason or f"robot: {exc}")
            return self._report
        self._report = ServoReport(r.sent + 1, r.failed, self.now_s(), r.fault_reason)
        return self._report


@dataclass(frozen=True)
class JointCommandInputs(Record):
    """A joint-position setpoint (CRTK ``servo_jp``; one element per joint, the backend's ``joint_units``)."""

    q_setpoint_joints: np.ndarray


class RobotJointCommandSink(LeafSystem):
    """Sends each joint-position setpoint to the robot (CRTK ``servo_jp``), once per update, while ENABLED.

    A command the backend refuses (:class:`~trocar.system.RobotError`: it has put the robot in FAULT) or one its
    check refuses (the wrong number of joints, a non-finite value: nothing is sent) is counted in ``failed`` and
    named in :attr:`ServoReport.fault_reason` for the supervisor, as :class:`RobotCommandSink` does.

    Parameters
    ----------
    robot : trocar.system.Robot
        A robot with joints (``joint_names``; a Dynamixel chain, the simulated wrist's three axes).
    now_s : callable ``() -> t_s``
        The executor's time now, stamped on each command sent.

    Notes
    -----
    Contract: a NaN setpoint is not sent (the declared fallback); ``reset()`` zeroes the counts.
    """

    Inputs = JointCommandInputs
    Outputs = ServoReport
    on_nan = "fallback"
    rate_hz = EVENT

    def __init__(self, robot: Robot, now_s: Callable[[], float]):
        if not isinstance(robot, Robot):
            raise ValidationError(f"Expected robot a trocar.system.Robot, got {type(robot).__name__}")
        if not robot.joint_names:
            raise ValidationError(f"Expected a robot with joints for servo_jp, got {robot.name} (no joint_names)")
        if not callable(now_s):
            raise ValidationError(f"Expected now_s a callable () -> t_s, got {now_s!r}")
        self.robot, self.now_s = robot, now_s
        self.reset()

    def reset(self) -> None:
        self._report = ServoReport(0, 0, -math.inf, "")

    def initial_output(self) -> ServoReport:
        return ServoReport(0, 0, -math.inf, "")

    def step(self, t: float, inputs: JointCommandInputs) -> ServoReport:
        r, robot = self._report, self.robot
        if robot.last_state is not OperatingState.ENABLED:
            return r
        try:
            robot.servo_jp(inputs.q_setpoint_joints)
        except (RobotError, ValidationError) as exc:
            self._report = ServoReport(r.sent, r.failed + 1, r.t_sent_s, r.fault_reason or f"robot: {exc}")
            return self._report
        self._report = ServoReport(r.sent + 1, r.failed, self.now_s(), r.fault_reason)
        return self._report
