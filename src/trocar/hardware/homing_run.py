"""Run the homing state machine against a servo (I/O), as a block diagram.

A *servo* here is anything with ``read_raw() -> (time_s, position_u32, current_u16)``,
``command(HomingCommand) -> goal ticks or None`` and ``torque_off()``: :class:`DriverServo`
wraps :class:`trocar.hardware.driver.MX106Driver` (a real MX-106 or the emulator);
:class:`trocar.sim.homing.bench.BenchServo` drives the physics directly (the study's fast path).

:func:`build_homing_diagram` wires the servo's read half (:class:`ServoReader`, periodic at the
sample period), a recorder, the state machine (:class:`~trocar.calibration.HomingStateMachine`,
event-driven), the servo's write half (:class:`ServoWriter`) and :class:`HomingSupervisor` (when the
run is over); :func:`run_homing` runs it under the simulated clock, or on the wall clock for hardware
(:class:`~trocar.system.RealTimeExecutor`, whose late ticks are skipped, not made up: see
``docs/homing.md``), and switches the torque off on any error, signal or lost bus.

Every run writes the CSV log ``time_s,present_position,present_current,goal_position`` with the
raw register values as read (position as unsigned 32-bit, current as unsigned 16-bit, before
sign decoding), which :func:`read_log` loads back for re-analysis.
"""

from __future__ import annotations

import contextlib
import csv
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from trocar._validation import check_positive
from trocar.calibration.homing import (
    CommunicationTimeoutError,
    HomingCommand,
    HomingConfig,
    HomingError,
    HomingResult,
    HomingSample,
    HomingStateMachine,
    ServoCommandInputs,
)
from trocar.devices import dynamixel as dx
from trocar.errors import ValidationError
from trocar.system import (
    EVENT,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    RealTimeExecutor,
    Record,
    Recorder,
    SimulatedClock,
    check_rate,
)

__all__ = [
    "Servo",
    "DriverServo",
    "ServoReading",
    "ServoGoal",
    "ServoReader",
    "ServoWriter",
    "SupervisorInputs",
    "HomingStatus",
    "HomingSupervisor",
    "HomingInterrupted",
    "raise_on_stop_signals",
    "build_homing_diagram",
    "log_rows",
    "HomingRun",
    "run_homing",
    "LOG_HEADER",
    "write_log",
    "read_log",
    "samples_from_log",
]

LOG_HEADER = ("time_s", "present_position", "present_current", "goal_position")


class Servo(Protocol):  # pragma: no cover - typing only
    def read_raw(self) -> tuple[float, int, int]: ...
    def command(self, cmd: HomingCommand) -> int | None: ...
    def torque_off(self) -> None: ...


class DriverServo:
    """Adapter from :class:`MX106Driver` to the runner's servo interface."""

    def __init__(self, driver, hardware_check_every: int = 200) -> None:
        self.driver = driver
        self.hardware_check_every = int(hardware_check_every)
        self._reads = 0

    def read_raw(self) -> tuple[float, int, int]:
        t, pos, cur = self.driver.read_state()
        self._reads += 1
        if self.hardware_check_every and self._reads % self.hardware_check_every == 0:
            status = self.driver.hardware_error_status()  # sync reads do not surface the alert bit
            if status:
                from trocar.devices.dynamixel import describe_hardware_error
                from trocar.hardware.driver import DynamixelHardwareError

                raise DynamixelHardwareError(
                    f"servo id {self.driver.dxl_id} on {self.driver.port} reports Hardware Error Status "
                    f"0x{status:02X} ({describe_hardware_error(status)})"
                )
        return t, pos, cur

    def command(self, cmd: HomingCommand) -> int | None:
        if cmd.torque is False:
            self.driver.torque_off()
            self._torque = False
            return None
        if cmd.torque is True and not getattr(self, "_torque", False):
            self.driver.torque_on()  # torque-on sets the goal to the present position
            self._torque = True
        if cmd.goal_position_rad is not None or cmd.profile_velocity_rad_s is not None:
            return self.driver.set_goal(cmd.goal_position_rad, cmd.profile_velocity_rad_s)
        return None

    def torque_off(self) -> None:
        self.driver.torque_off(best_effort=True)


# ----------------------------------------------------------------------------- the blocks


@dataclass(frozen=True)
class ServoReading(Record):
    """One state read of the servo: the homing sample plus the raw register words as read.

    ``time_s`` is the time since the first read (what the state machine sees), ``device_time_s``
    the servo's own clock (the Realtime Tick, or the simulated bench's time): the sample carries
    its own time, so the same diagram runs under the simulated and under a wall clock.
    """

    time_s: float
    position_rad: float
    current_a: float
    device_time_s: float
    present_position_raw: int  # Present Position, unsigned 32-bit as on the bus
    present_current_raw: int  # Present Current, unsigned 16-bit as on the bus


@dataclass(frozen=True)
class ServoGoal(Record):
    """What the servo was last told: Goal Position (unsigned 32-bit; ``None`` before the first goal)
    and the sample time of the last command applied (``-inf`` before the first)."""

    goal_position_raw: int | None = None
    t_sample_s: float = -math.inf


class ServoReader(LeafSystem):
    """The servo's state as a periodic source (the read half of :class:`Servo`'s work as a block).

    Each step reads ``servo.read_raw()`` once (one bus transaction on hardware; one period of the
    physics on :class:`~trocar.sim.homing.bench.BenchServo`) and decodes it exactly as the homing
    log is decoded (two's complement, ticks -> rad, 3.36 mA units -> A). A driver error is raised
    as the homing error it means (a hardware fault: :class:`HomingError`; a bus failure after the
    driver's retries: :class:`CommunicationTimeoutError`), which stops the run (the caller turns the
    torque off). No input, so no NaN, stale or out-of-order input; the output is NaN before the
    first read (``initial_output``). ``reset()`` forgets the first read's time and resets the servo
    if it can be reset (the simulated bench; real hardware cannot be rewound).

    Parameters
    ----------
    servo : Servo
    rate_hz : float
        Sample rate, ``1 / HomingConfig.sample_period_s``.
    """

    Outputs = ServoReading

    on_nan = "none"

    def __init__(self, servo, rate_hz: float) -> None:
        for attr in ("read_raw", "command", "torque_off"):
            if not callable(getattr(servo, attr, None)):
                raise ValidationError(
                    f"Expected servo with read_raw(), command() and torque_off(), got {type(servo).__name__} without "
                    f"{attr}()"
                )
        self.servo = servo
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None:
            raise ValidationError("Expected rate_hz a positive number of Hz for the servo reader (periodic), got None")
        self._t0: float | None = None

    def initial_output(self) -> ServoReading:
        nan = math.nan
        return ServoReading(nan, nan, nan, nan, 0, 0)

    def reset(self) -> None:
        self._t0 = None
        if callable(getattr(self.servo, "reset", None)):
            self.servo.reset()

    def step(self, t: float, inputs=None) -> ServoReading:
        try:
            t_dev, pos_u32, cur_u16 = self.servo.read_raw()
        except HomingError:
            raise
        except Exception as exc:  # noqa: BLE001 - any driver failure, mapped to the homing error it means
            _raise_as_homing_error(exc, self._t0)
        if self._t0 is None:
            self._t0 = t_dev
        pos_u32 &= 0xFFFFFFFF
        cur_u16 &= 0xFFFF
        return ServoReading(
            t_dev - self._t0,
            dx.rad_from_ticks(dx.to_signed(pos_u32, 32)),
            dx.amps_from_current_raw(cur_u16),
            float(t_dev),
            int(pos_u32),
            int(cur_u16),
        )


class ServoWriter(LeafSystem):
    """Servo commands to the bus (the write half of :class:`Servo`'s work as a block); event-driven.

    Steps after each new command of the homing state machine, in the same instant as the sample it
    answers (so on hardware the command leaves right after the read, as in Yi's loop). A command is
    applied once: only if its ``t_sample_s`` is later than the last applied (a held command is not
    re-sent; an unstamped ``-inf`` or NaN-stamped command is never sent). A driver error is raised
    as the homing error it means, as in :class:`ServoReader`. The output is the Goal Position in
    force (for the log's ``goal_position`` column). ``reset()`` forgets what was applied and resets
    the servo if it can be reset.
    """

    Inputs = ServoCommandInputs
    Outputs = ServoGoal
    on_nan = {"*": "fault", "t_sample_s": "hold"}
    on_stale = "hold"
    rate_hz = EVENT

    def __init__(self, servo) -> None:
        if not callable(getattr(servo, "command", None)):
            raise ValidationError(f"Expected servo with command(), got {type(servo).__name__}")
        self.servo = servo
        self._out = ServoGoal()

    def initial_output(self) -> ServoGoal:
        return ServoGoal()

    def reset(self) -> None:
        self._out = ServoGoal()
        if callable(getattr(self.servo, "reset", None)):
            self.servo.reset()

    def step(self, t: float, inputs: ServoCommandInputs) -> ServoGoal:
        cmd = inputs.command
        if not cmd.t_sample_s > self._out.t_sample_s:  # held, unstamped (-inf) or NaN: not sent
            return self._out
        try:
            g = self.servo.command(cmd)
        except HomingError:
            raise
        except Exception as exc:  # noqa: BLE001 - any driver failure, mapped to the homing error it means
            _raise_as_homing_error(exc, None)
        goal = self._out.goal_position_raw if g is None else dx.to_unsigned(int(g), 32)
        self._out = ServoGoal(goal, float(cmd.t_sample_s))
        return self._out


@dataclass(frozen=True)
class SupervisorInputs(Record):
    time_s: float
    device_time_s: float
    done: bool


@dataclass(frozen=True)
class HomingStatus(Record):
    """Whether the run is over: ``settled`` (done, and ``settle_s`` spent moving to the home) or
    ``timed_out`` (``max_time_s`` since the first sample without finishing); ``t_done_s`` is the
    device time of the sample at which the state machine finished (``-inf`` before: "no such
    sample yet", the contract's convention for a time not yet reached)."""

    t_done_s: float = -math.inf
    settled: bool = False
    timed_out: bool = False


class HomingSupervisor(LeafSystem):
    """When a homing run stops (pure, event-driven on each sample and command).

    The state machine finishing (its command's ``done``) starts the settle time; the run is
    ``settled`` at the first sample ``settle_s`` after that (device time), and ``timed_out`` at the
    first sample more than ``max_time_s`` after the first one while not settled (the runner then
    raises a :class:`HomingError`). A NaN time never settles and never times out (the state
    machine has already failed on it). ``reset()`` forgets the finish time.
    """

    Inputs = SupervisorInputs
    Outputs = HomingStatus
    rate_hz = EVENT

    def __init__(self, settle_s: float = 0.3, max_time_s: float = 60.0) -> None:
        self.settle_s = check_positive(settle_s, "settle_s", allow_zero=True)
        self.max_time_s = check_positive(max_time_s, "max_time_s")
        self.reset()

    def initial_output(self) -> HomingStatus:
        return HomingStatus()

    def reset(self) -> None:
        self._t_done: float | None = None

    def step(self, t: float, inputs: SupervisorInputs) -> HomingStatus:
        settled = False
        if self._t_done is None:
            if inputs.done:
                self._t_done = float(inputs.device_time_s)
        elif inputs.device_time_s - self._t_done >= self.settle_s:
            settled = True
        timed_out = not settled and inputs.time_s > self.max_time_s
        return HomingStatus(-math.inf if self._t_done is None else self._t_done, settled, timed_out)


LOG_PORTS = {"time_s": float, "present_position_raw": int, "present_current_raw": int, "goal_position_raw": int | None}


def build_homing_diagram(servo, config: HomingConfig, *, settle_s: float = 0.3, max_time_s: float = 60.0) -> Diagram:
    """Yi's homing loop as a diagram over one servo::

        reader --time_s, position_rad, current_a---------------> machine
        reader --time_s, present_position_raw, present_current_raw--> log
        writer --goal_position_raw-------------------------------> log
        machine --(the whole command)----------------------------> writer.command
        reader --time_s, device_time_s; machine --done-----------> supervisor

    In each sample period, in this order: ``reader`` (:class:`ServoReader`) reads the servo, ``log``
    (:class:`~trocar.system.Recorder`) logs the raw words with the goal in force, ``machine``
    (:class:`~trocar.calibration.HomingStateMachine`) steps on the sample, ``writer``
    (:class:`ServoWriter`) sends its command, ``supervisor`` (:class:`HomingSupervisor`) says when
    the run is over. ``servo`` is anything with the :class:`Servo` interface: the MX-106 driver
    (:class:`DriverServo`) or the simulated bench (:class:`~trocar.sim.homing.bench.BenchServo`).
    """
    if not isinstance(config, HomingConfig):
        raise ValidationError(f"Expected config a HomingConfig, got {type(config).__name__}")
    b = DiagramBuilder()
    b.add("reader", ServoReader(servo, 1.0 / config.sample_period_s))
    b.add("log", Recorder(LOG_PORTS))
    b.add("machine", HomingStateMachine(config))
    b.add("writer", ServoWriter(servo))
    b.add("supervisor", HomingSupervisor(settle_s, max_time_s))
    b.connect("reader", "machine")
    b.connect("reader", "log")
    b.connect("writer.goal_position_raw", "log.goal_position_raw")
    b.connect("machine", "writer.command")
    b.connect("reader", "supervisor")
    b.connect("machine.done", "supervisor.done")
    return b.build()


def log_rows(log: Recorder) -> list[tuple[float, int, int, int]]:
    """The CSV log's rows from the diagram's recorder: ``(time_s rounded to 1 us, position u32,
    current u16, goal u32)``, the goal being the first read position until the first goal is sent."""
    cols = log.columns()
    rows = []
    first = cols["present_position_raw"][0] if cols["present_position_raw"] else 0
    for t, p, c, g in zip(
        cols["time_s"], cols["present_position_raw"], cols["present_current_raw"], cols["goal_position_raw"]
    ):
        rows.append((round(t, 6), p, c, first if g is None else g))
    return rows


class HomingInterrupted(HomingError):
    """The run was stopped by a signal (SIGTERM, SIGHUP); the torque was switched off."""


@contextlib.contextmanager
def raise_on_stop_signals():
    """While inside, SIGTERM and SIGHUP raise :class:`HomingInterrupted` in the main thread, so that
    the runner's torque-off and the driver's ``with`` exit run (SIGINT already raises
    ``KeyboardInterrupt``); the previous handlers are restored on leaving. Nested use is harmless."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise HomingInterrupted(f"homing stopped by {signal.Signals(signum).name}; torque switched off")

    saved = {}
    for s in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if s is not None:
            saved[s] = signal.signal(s, handler)
    try:
        yield
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


@dataclass
class HomingRun:
    """A finished run: result (None on failure), raw log rows, error (None on success), the run's wall
    time, and on the wall clock (``pace=True``) the executor's timing
    (:meth:`~trocar.system.RealTimeExecutor.stats`: lateness, ``overruns``, ``skipped_instants``, ...;
    None under the simulated clock)."""

    result: HomingResult | None
    rows: list[tuple[float, int, int, int]]
    error: BaseException | None
    wall_time_s: float
    timing: dict | None = None


def run_homing(
    servo,
    config: HomingConfig,
    *,
    log_path: str | Path | None = None,
    pace: bool = False,
    max_time_s: float = 60.0,
    settle_s: float = 0.3,
    raise_errors: bool = True,
    stop_on_signals: bool = False,
) -> HomingRun:
    """Home ``servo`` with ``config`` by running :func:`build_homing_diagram`; torque goes off on any failure.

    Runs until the supervisor says settled or timed out, under :class:`~trocar.system.SimulatedClock`
    (``pace=False``: a lockstep emulator or the direct physics, whose clock advances per read) or
    :class:`~trocar.system.RealTimeExecutor` (``pace=True``: hardware, the realtime emulator; one read per
    sample period of the wall clock, a late tick's missed instants skipped, never made up in a burst:
    ``docs/homing.md`` says why; no real-time options requested). On any exception while running (a
    homing failure, a bus failure, a hardware error, Ctrl-C, and with ``stop_on_signals`` SIGTERM/SIGHUP
    as :class:`HomingInterrupted`) the torque is switched off (best effort) before anything else; the
    log is written in every case. On the wall clock with ``stop_on_signals``, SIGINT and SIGTERM stop
    the executor at the end of its tick (a bus transaction is never cut in half) and are then raised as
    ``KeyboardInterrupt`` and :class:`HomingInterrupted`, through the same torque-off.

    Parameters
    ----------
    max_time_s : float
        Time since the first sample (servo time) after which the run is abandoned (a :class:`HomingError`).
    settle_s : float
        Time spent moving to the home after success (logged, not part of the result).
    stop_on_signals : bool
        Turn SIGTERM and SIGHUP into :class:`HomingInterrupted` while running (the command line
        does; a study worker must not); on the wall clock, SIGINT and SIGTERM are then the executor's.
    """
    t_wall0 = time.monotonic()
    diagram = build_homing_diagram(servo, config, settle_s=settle_s, max_time_s=max_time_s)
    machine = diagram.system("machine")
    rate_hz = 1.0 / config.sample_period_s
    clock = RealTimeExecutor(diagram, handle_signals=stop_on_signals) if pace else SimulatedClock(diagram, rate_hz)
    err: BaseException | None = None

    def over(t, d) -> bool:
        s = d.output("supervisor")
        return s.settled or s.timed_out

    try:
        with raise_on_stop_signals() if stop_on_signals else contextlib.nullcontext():
            # a backstop a few periods beyond the supervisor's own limit (reached only if the servo's clock stalls)
            clock.run(max_time_s + settle_s + 10 * config.sample_period_s, until=over)
            _raise_on_stop_reason(getattr(clock, "stop_reason", None))
            status = diagram.output("supervisor")
            if not status.settled:
                raise HomingError(
                    f"homing did not finish within {max_time_s} s (state {machine.state}, "
                    f"{len(machine.contacts)} contacts)"
                )
    except BaseException as exc:  # noqa: BLE001 - torque off on anything, Ctrl-C and signals included
        err = exc
        try:
            servo.torque_off()
        except BaseException:  # noqa: BLE001, S110 - already failing; the original error is what matters
            pass
    finally:
        rows = log_rows(diagram.system("log"))
        if log_path is not None:
            write_log(log_path, rows)
    timing = clock.stats() if pace else None
    run = HomingRun(machine.result_, rows, err, time.monotonic() - t_wall0, timing)
    if err is not None and raise_errors:
        raise err
    return run


def _raise_on_stop_reason(reason: str | None) -> None:
    """A wall-clock run stopped by a signal (:attr:`RealTimeExecutor.stop_reason`) as the error it means:
    SIGINT as ``KeyboardInterrupt`` (as Ctrl-C always was), SIGTERM as :class:`HomingInterrupted`."""
    if reason == "SIGINT":
        raise KeyboardInterrupt
    if reason == "SIGTERM":
        raise HomingInterrupted("homing stopped by SIGTERM; torque switched off")


def _raise_as_homing_error(exc: BaseException, t0) -> None:
    """Re-raise a driver error as the homing error it means (hardware fault or bus failure)."""
    from trocar.hardware.driver import (
        DynamixelCommError,
        DynamixelError,
        DynamixelHardwareError,
    )

    if isinstance(exc, DynamixelHardwareError):
        raise HomingError(f"servo hardware error while homing: {exc}") from exc
    if isinstance(exc, (DynamixelCommError, DynamixelError)):
        raise CommunicationTimeoutError(f"bus failure while homing: {exc}") from exc
    raise exc


def write_log(path: str | Path, rows) -> None:
    """Write the CSV log (header :data:`LOG_HEADER`, raw register values)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(LOG_HEADER)
        for t, p, c, g in rows:
            w.writerow((f"{t:.6f}", int(p), int(c), int(g)))


def read_log(path: str | Path) -> list[tuple[float, int, int, int]]:
    """Rows of a CSV log; raises :class:`ValidationError` naming the file and line on bad input."""
    path = Path(path)
    if not path.is_file():
        raise ValidationError(f"Expected --log to be an existing CSV file, got {str(path)!r}")
    try:
        return _read_log_rows(path)
    except UnicodeDecodeError as exc:  # a binary file, another encoding: one line, not a traceback
        raise ValidationError(
            f"Expected {path} to be a UTF-8 CSV log, got the byte 0x{exc.object[exc.start]:02x} (a binary file?)"
        ) from None


def _read_log_rows(path: Path) -> list[tuple[float, int, int, int]]:
    rows = []
    with path.open(newline="", encoding="utf-8") as fh:
        r = csv.reader(fh)
        header = next(r, None)
        if header is None or tuple(h.strip() for h in header) != LOG_HEADER:
            raise ValidationError(f"Expected the header {','.join(LOG_HEADER)} in {path}, got {header}")
        for n, line in enumerate(r, start=2):
            if not line:
                continue
            try:
                t, p, c, g = float(line[0]), int(line[1]), int(line[2]), int(line[3])
            except (ValueError, IndexError) as exc:
                raise ValidationError(
                    f"{path}:{n}: expected time_s,present_position,present_current,goal_position, got {line}"
                ) from exc
            if not (0 <= p < 2**32 and 0 <= c < 2**16 and 0 <= g < 2**32 and math.isfinite(t)):
                raise ValidationError(f"{path}:{n}: raw values out of range (position/goal u32, current u16): {line}")
            rows.append((t, p, c, g))
    if not rows:
        raise ValidationError(f"Expected at least one sample in {path}")
    return rows


def samples_from_log(rows) -> list[HomingSample]:
    """Decode raw log rows into :class:`HomingSample` (two's complement, ticks -> rad, units -> A)."""
    return [HomingSample(t, dx.rad_from_ticks(dx.to_signed(p, 32)), dx.amps_from_current_raw(c)) for t, p, c, _ in rows]
