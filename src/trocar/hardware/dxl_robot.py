"""A chain of MX-106 joints as a robot: ``servo_jp`` / ``measured_js`` on the bus, Cartesian
commands through a kinematics object, ``home()`` the sensorless homing of each joint.

Joint positions are relative to each joint's home, found by Yi's sensorless homing
(:func:`trocar.hardware.homing_run.run_homing`: sweep to both channel walls by motor current, home
the midpoint), or given as a saved calibration (``home_deg``, motor-frame degrees, the ``home_deg``
that ``trocar home`` prints). Until then ``is_homed`` is False and motion commands are refused.

Per control tick: one ``GroupSyncRead`` of every joint (position, velocity, current, device time)
and, for a command, one ``GroupSyncWrite`` of every Goal Position. Joints run in current-based
position mode (Operating Mode 5) with a Goal Current cap, so a blocked joint pushes with a bounded
force.

Safety: a bus failure after the retries, a Hardware Error Status or a tripped bus watchdog
(checked every ``check_every`` reads) is a FAULT; FAULT and ``disable()`` switch torque off on
every joint (best effort: if the bus itself failed, each servo's bus watchdog, ``watchdog_s``,
stops its motor when the instructions stop). ``pause()`` holds the present position with torque on.
Commands are checked against the kinematics' joint limits before anything is sent.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError
from trocar.geometry import check_positive
from trocar.hardware._dxl_chain import ChainJointServo, DynamixelChain
from trocar.hardware.kinematics import check_kinematics, load_kinematics
from trocar.system._robot import Robot
from trocar.system._robot_values import (
    JointState,
    RobotCapabilityError,
    RobotError,
    StampedPose,
)

__all__ = ["DynamixelRobot"]

NOMINAL_CENTRE_DEG = 180.0  # Goal Position 2048, the MX-106's centre: the joint zero before homing


class DynamixelRobot(Robot):
    """MX-106 joints ``ids`` on the bus at ``port``.

    Parameters
    ----------
    port : str
        Serial device (``/dev/ttyUSB0``) or the emulator's pseudo-terminal.
    ids : sequence of int
        Servo ids in joint order.
    kinematics : object or str, optional
        A kinematics object (see :mod:`trocar.hardware.kinematics`) or ``"module:attribute"``; without
        one the robot takes joint commands only. Its joint count must equal ``len(ids)``.
    homing : HomingConfig or sequence of them, optional
        The sensorless homing of each joint (default ``HomingConfig()``: the improved method, 1.2 A contact current).
    home_deg : sequence of float, optional
        A saved home per joint (motor frame, deg): the robot starts homed.
    goal_current_a : float
        Goal Current cap in operation (default 1.5 A; assumption: above the test bed's free-sliding
        current of up to 0.9 A, Yi 4.2.3, below the 2.0 A safety limit of the homing).
    profile_velocity_rad_s : float or None
        Profile Velocity in operation (None: the servo's maximum).
    watchdog_s : float or None
        Bus watchdog of each servo (default 0.1 s; None: off).
    joint_tolerance_rad : float
        When a move has arrived (default 0.5 deg: about 6 encoder ticks; assumption).
    homing_pace : bool
        Pace the homing samples on the wall clock (True for hardware; False for the lockstep emulator).
        After homing every joint, the robot moves to the joint zero (every joint at its home) and holds.
    check_every : int
        Read Hardware Error Status and Bus Watchdog every this many state reads (default 50).
    baudrate, retries : as :class:`~trocar.hardware._dxl_chain.DynamixelChain`
    **kwargs
        ``clock``, ``sleep``, ``poll_s``: as :class:`~trocar.system.Robot`.
    """

    def __init__(
        self,
        port: str,
        ids=(1, 2, 3),
        *,
        kinematics=None,
        homing=None,
        home_deg=None,
        goal_current_a: float = 1.5,
        profile_velocity_rad_s: float | None = None,
        watchdog_s: float | None = 0.1,
        joint_tolerance_rad: float = math.radians(0.5),
        homing_pace: bool = True,
        check_every: int = 50,
        baudrate: int = 1_000_000,
        retries: int = 3,
        **kwargs,
    ):
        from trocar.calibration.homing import HomingConfig

        self.chain = DynamixelChain(port, ids, baudrate=baudrate, retries=retries)
        n = len(self.chain.ids)
        if isinstance(kinematics, str):
            kinematics = load_kinematics(kinematics)
        self.kinematics = None if kinematics is None else check_kinematics(kinematics)
        if self.kinematics is not None and len(self.kinematics.joint_names) != n:
            raise ValidationError(
                f"Expected kinematics with {n} joints (one per id {self.chain.ids}), got "
                f"{len(self.kinematics.joint_names)} ({', '.join(self.kinematics.joint_names)})"
            )
        self.joint_names = (
            tuple(self.kinematics.joint_names)
            if self.kinematics is not None
            else tuple(f"id{i}" for i in self.chain.ids)
        )
        self.joint_units = ("rad",) * n
        self.joint_effort_units = ("A",) * n  # measured_js().effort: each motor's Present Current
        super().__init__(f"dxl:{port}", **kwargs)
        lim = getattr(self.kinematics, "joint_limits_rad", None)
        self.joint_limits_rad = None if lim is None else np.asarray(lim, dtype=float).reshape(n, 2)
        homing = HomingConfig() if homing is None else homing
        self.homing = [homing] * n if isinstance(homing, HomingConfig) else list(homing)
        if len(self.homing) != n or not all(isinstance(h, HomingConfig) for h in self.homing):
            raise ValidationError(f"Expected homing to be a HomingConfig or {n} of them, got {homing!r}")
        if home_deg is None:
            self.home_rad = None
        else:
            h = np.asarray(home_deg, dtype=float)
            if h.shape != (n,) or not np.all(np.isfinite(h)):
                raise ValidationError(f"Expected home_deg with {n} finite angles (one per joint), got {home_deg!r}")
            self.home_rad = np.radians(h)
        if not (math.isfinite(goal_current_a) and 0 < goal_current_a <= 2047 * dx.CURRENT_A_PER_UNIT):
            raise ValidationError(
                f"Expected goal_current_a in (0, {2047 * dx.CURRENT_A_PER_UNIT:.2f}] A, got {goal_current_a}"
            )
        self.goal_current_a = float(goal_current_a)
        self.profile_velocity_rad_s = (
            None if profile_velocity_rad_s is None else check_positive(profile_velocity_rad_s, "profile_velocity_rad_s")
        )
        if watchdog_s is not None and not (0.02 <= watchdog_s <= 127 * 0.02):
            raise ValidationError(f"Expected watchdog_s in [0.02, 2.54] s or None, got {watchdog_s}")
        self.watchdog_s = watchdog_s
        self.joint_tolerance_rad = check_positive(joint_tolerance_rad, "joint_tolerance_rad")
        self.homing_pace = bool(homing_pace)
        self.check_every = int(check_every)
        self.home_move_timeout_s = 10.0  # the move to the home after homing (assumption: 180 deg at >= 18 deg/s)
        self.home_results_: list = []
        self._js = JointState.invalid(n)
        self._reads = 0
        self._goal_q: np.ndarray | None = None

    # ------------------------------------------------------------------ link
    def connect(self) -> DynamixelRobot:
        """Open the bus and ping every joint; returns self."""
        if not self.chain.is_connected:
            self.chain.connect()
        return self

    def _zero_rad(self) -> np.ndarray:
        return (
            self.home_rad
            if self.home_rad is not None
            else np.full(len(self.chain.ids), math.radians(NOMINAL_CENTRE_DEG))
        )

    def _refresh(self) -> None:
        if not self.chain.is_connected or self._state.value == "FAULT":
            return  # in FAULT the bus is left alone until enable()
        states = self.chain.read_states()
        t = float(self._clock())
        pos = np.array([dx.rad_from_ticks(dx.to_signed(p, 32)) for _, p, _, _ in states])
        vel = np.array([dx.rad_s_from_velocity_raw(dx.to_signed(v, 32)) for _, _, _, v in states])
        cur = np.array([dx.amps_from_current_raw(c & 0xFFFF) for _, _, c, _ in states])
        self._js = JointState(t, pos - self._zero_rad(), vel, cur)
        self._reads += 1
        if self.check_every and self._reads % self.check_every == 0:
            self._check_servos()

    def _check_servos(self) -> None:
        for i in self.chain.ids:
            status = self.chain.read(MX106.HARDWARE_ERROR_STATUS, i)
            if status:
                raise RobotError(
                    f"servo id {i} reports Hardware Error Status 0x{status:02X} ({dx.describe_hardware_error(status)})"
                )
            if self.watchdog_s is not None and self.chain.read(MX106.BUS_WATCHDOG, i) == -1:
                raise RobotError(
                    f"servo id {i}: bus watchdog tripped (no instruction for more than {self.watchdog_s * 1e3:.0f} ms)"
                )

    @property
    def capabilities(self) -> frozenset[str]:
        """Joint feedback and joint position commands; the Cartesian ones with kinematics only. No effort commands:
        the joints run in current-based position mode (Goal Current is a cap, not a setpoint)."""
        caps = super().capabilities
        return caps if self.kinematics is not None else caps - {"measured_cp", "servo_cp", "move_cp"}

    def _capability_hint(self, command: str) -> str:
        if command in ("measured_cp", "servo_cp", "move_cp") and self.kinematics is None:
            return f"{command} needs --kinematics module:attribute"
        return ""

    # ------------------------------------------------------------------ values
    def _measured_js(self) -> JointState:
        return self._js

    def _measured_cp(self) -> StampedPose:
        if self.kinematics is None:
            raise RobotCapabilityError(
                f"{self.name} has no kinematics: measured_cp needs --kinematics module:attribute"
            )
        js = self._js
        if not js.valid:
            return StampedPose.invalid()
        return StampedPose(js.t_s, self.kinematics.forward(js.position))

    # ------------------------------------------------------------------ commands
    def _check_limits(self, q: np.ndarray, what: str) -> None:
        if self.joint_limits_rad is None:
            return
        for j, (v, (lo, hi)) in enumerate(zip(q, self.joint_limits_rad)):
            if not lo <= v <= hi:
                raise ValidationError(
                    f"Expected {what}[{j}] ({self.joint_names[j]}) in "
                    f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg, got {math.degrees(v):.2f} deg"
                )

    def servo_jp(self, q) -> None:
        self._check_limits(self._check_q(q, "q"), "q")
        super().servo_jp(q)

    def servo_cp(self, T_world_tool) -> None:
        if self.kinematics is None:
            raise RobotCapabilityError(f"{self.name} has no kinematics: servo_cp needs --kinematics module:attribute")
        from trocar.system._robot import check_pose

        T = check_pose(T_world_tool, "T_world_tool")
        seed = self._js.position if self._js.valid else np.zeros(len(self.chain.ids))
        q = np.asarray(self.kinematics.inverse(T, seed), dtype=float)
        self._check_limits(q, "inverse kinematics of T_world_tool: q")
        self._pending_q = q
        super().servo_cp(T)

    def _send_cp(self, T: np.ndarray) -> None:
        self._send_jp(self._pending_q)

    def _send_jp(self, q: np.ndarray) -> None:
        motor = q + self._zero_rad()
        self.chain.write_goals({i: dx.ticks_from_rad(m) for i, m in zip(self.chain.ids, motor)})
        self._goal_q = q.copy()
        nan = np.full(len(q), np.nan)
        self._setpoint_js = JointState(self._clock(), q.copy(), nan, nan)
        if self.kinematics is not None:
            self._setpoint_cp = StampedPose(self._setpoint_js.t_s, self.kinematics.forward(q))

    def _reached_jp(self, q_goal: np.ndarray) -> bool:
        js = self._js
        return js.valid and float(np.max(np.abs(js.position - q_goal))) <= self.joint_tolerance_rad

    def _reached_cp(self, T_goal: np.ndarray) -> bool:
        return self._goal_q is not None and self._reached_jp(self._goal_q)

    # ------------------------------------------------------------------ power
    def _configure(self, i: int, goal_current_a: float) -> None:
        c = self.chain
        c.write(MX106.TORQUE_ENABLE, i, 0)
        status = c.read(MX106.HARDWARE_ERROR_STATUS, i)
        if status:
            raise RobotError(
                f"servo id {i} reports Hardware Error Status 0x{status:02X} ({dx.describe_hardware_error(status)}); "
                f"reboot it"
            )
        if c.read(MX106.OPERATING_MODE, i) != dx.OPERATING_MODE_CURRENT_BASED_POSITION:
            c.write(MX106.OPERATING_MODE, i, dx.OPERATING_MODE_CURRENT_BASED_POSITION)
        units = int(round(goal_current_a / dx.CURRENT_A_PER_UNIT))
        limit = c.read(MX106.CURRENT_LIMIT, i)
        if units > limit:
            raise ValidationError(
                f"Expected goal current <= Current Limit {limit * dx.CURRENT_A_PER_UNIT:.3f} A of servo id {i}, "
                f"got {goal_current_a}"
            )
        c.write(MX106.GOAL_CURRENT, i, units)
        pv = (
            0
            if self.profile_velocity_rad_s is None
            else max(1, abs(dx.velocity_raw_from_rad_s(self.profile_velocity_rad_s)))
        )
        c.write(MX106.PROFILE_VELOCITY, i, pv)
        c.write(MX106.BUS_WATCHDOG, i, 0)  # clears a tripped watchdog
        if self.watchdog_s is not None:
            c.write(MX106.BUS_WATCHDOG, i, int(round(self.watchdog_s / dx.BUS_WATCHDOG_S_PER_UNIT)))

    def _enable(self) -> None:
        self.connect()
        try:
            for i in self.chain.ids:
                self._configure(i, self.goal_current_a)
            for i in self.chain.ids:
                self.chain.write(MX106.TORQUE_ENABLE, i, 1)  # torque-on sets each goal to the present position
        except BaseException:
            self.chain.torque_off_all()
            raise
        self._goal_q = None

    def _home(self) -> None:
        from trocar.hardware.homing_run import run_homing

        homes, results = [], []
        for i, cfg in zip(self.chain.ids, self.homing):
            self._configure(i, cfg.contact_current_a)
            run = run_homing(ChainJointServo(self.chain, i), cfg, pace=self.homing_pace)
            results.append(run.result)
            homes.append(math.radians(run.result.home_deg))
        self.home_rad = np.array(homes)
        self.home_results_ = results
        self._enable()  # operating current, profile, watchdogs cleared (the other joints were silent), torque on
        self._js = JointState.invalid(len(self.chain.ids))
        # then go to the joint zero (the home of every joint), as the dVRK does after homing
        zero = np.zeros(len(self.chain.ids))
        self._send_jp(zero)
        deadline = self._clock() + self.home_move_timeout_s
        while True:
            self._refresh()
            if self._reached_jp(zero):
                break
            if self._clock() >= deadline:
                raise RobotError(
                    f"the joints did not reach their home within {self.home_move_timeout_s:g} s "
                    f"(at {np.degrees(self._js.position).round(2).tolist()} deg)"
                )
            self._sleep(self.poll_s)

    @property
    def _homed(self) -> bool:
        return self.home_rad is not None

    def _hold(self, kind: str) -> None:
        self._goal_q = None
        n = len(self.chain.ids)
        if kind == "pause" and self._js.valid:
            try:
                self._send_jp(np.array(self._js.position))  # hold the present position, torque on
                return
            except Exception:  # noqa: BLE001 - cannot hold: fall through to torque off
                pass
        self.torque_off_confirmed = self.chain.torque_off_all()
        self._setpoint_js = JointState.invalid(n)
        self._setpoint_cp = StampedPose.invalid()

    def _close(self) -> None:
        self.chain.close(torque_off=True)
