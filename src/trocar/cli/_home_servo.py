"""``trocar home --port`` / ``--emulate``: a homing run on an MX-106 bus, in named stages.

The run goes through :data:`HOME_STAGES`, each recorded with its time in the run directory's manifest
(``stages``, by :class:`trocar.runner.RunStages`) and shown on the status line (stderr)::

    warming -> connecting -> waiting -> armed -> homing -> stopping

- ``warming``: the homing state machine run once, offline, on the simulated test bed
  (:class:`~trocar.sim.homing.bench.BenchServo`, the same :class:`~trocar.calibration.homing.HomingConfig`
  but for the contact current, which the bed's sheath sets), so that every path of the loop (the
  diagram, the contact detection and its fits) has run once before the servo is touched. There is no
  compiled (numba) kernel on this path, and the homing run requests no real-time options (it runs on
  :class:`~trocar.system.RealTimeExecutor` with none of ``SCHED_FIFO``, affinity, ``mlockall`` or
  ``gc.freeze``), so there is nothing else to warm. It comes first because it needs nothing from the
  servo: the port is not held while it runs.
- ``connecting``: the port opened, the servo pinged and its model checked, then configured (torque off,
  current-based position mode, the Goal Current cap, the bus watchdog); with ``--emulate``, the emulator
  started first.
- ``waiting``: the first complete sample of the servo, i.e. its first good status read: the homing loop's first
  sync read of Realtime Tick..Present Position answered (the driver's retries included), torque still off
  (Hardware Error Status was read as 0 by the configuration just before). No extra read is made for it.
- ``armed``: torque enabled (the state machine's first command), the servo holding where it is.
- ``homing``: from the first goal sent (the sweeps) to the end of the state machine and its settle time.
- ``stopping``: the run over (done, or an error, a signal, a lost bus: torque already switched off by
  :func:`~trocar.hardware.homing_run.run_homing`); the port is closed (torque off again) right after.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable

#: The stages of a homing run on a servo, in order.
HOME_STAGES = ("warming", "connecting", "waiting", "armed", "homing", "stopping")

_WARM_START_DEG = 10.0  # the simulated bed's start, off its home (any start within the walls does)


class StagedServo:
    """A servo (:class:`~trocar.hardware.homing_run.Servo`) that reports its first good status read (``waiting``
    done), enters ``armed`` when the torque is enabled and ``homing`` at the first goal.

    The state machine's first command enables the torque and sends the first goal together; this splits it:
    the torque on alone (the servo then holds its present position), ``armed`` entered, then the goal
    (``homing``). The servo sees the same reads and writes in the same order as without it (so the emulated
    run's log is the same, byte for byte).

    Parameters
    ----------
    servo : Servo
        What is driven (:class:`~trocar.hardware.homing_run.DriverServo`).
    enter : callable(stage, detail)
        :meth:`trocar.runner.RunStages.enter`.
    found : callable(str), optional
        Told the first status read (position, current), in the ``waiting`` stage.
    """

    def __init__(self, servo, enter: Callable[[str, str], None], found: Callable[[str], None] | None = None) -> None:
        self.servo, self.enter, self.found = servo, enter, found
        self.sampled = self.armed = self.homing = False

    def read_raw(self) -> tuple[float, int, int]:
        t, pos, cur = self.servo.read_raw()
        if not self.sampled:
            self.sampled = True
            if self.found is not None:
                self.found(_describe_sample(pos, cur))
        return t, pos, cur

    def command(self, cmd) -> int | None:
        if cmd.torque is True and not self.armed:
            self.servo.command(dataclasses.replace(cmd, goal_position_rad=None, profile_velocity_rad_s=None))
            self.armed = True
            self.enter("armed", "torque on, holding the present position")
        moves = cmd.goal_position_rad is not None or cmd.profile_velocity_rad_s is not None
        if self.armed and moves and not self.homing and cmd.torque is not False:
            self.homing = True
            self.enter("homing", "first goal sent")
        return self.servo.command(cmd)

    def torque_off(self) -> None:
        self.servo.torque_off()


def warm_up(config, sheath: str = "straight") -> str:
    """Run the homing state machine of ``config`` once on the simulated test bed (``sheath``, the report's
    contact current of that sheath, no noise); returns what was done, for the ``warming`` stage.

    Every path of the loop runs once here. Measured on the straight sheath (2 cores, load 3): the first run in a
    process takes about 1.7 times as long as the next (0.87 s against 0.52 s), and its slowest steps, the contact
    fits (8-12 ms once warm, longer than the 5 ms sample period: on the wall clock the instants they overrun are
    skipped and counted, see ``docs/homing.md``), 4-6 ms more.
    """
    import time

    from trocar.calibration.homing import HomingError
    from trocar.hardware.homing_run import HomingInterrupted, run_homing
    from trocar.sim.homing.bench import REPORT_CONTACT_CURRENT_A, BenchServo, TendonBench, setup_seeded

    t0 = time.monotonic()
    cfg = dataclasses.replace(config, contact_current_a=REPORT_CONTACT_CURRENT_A[sheath])
    bench = TendonBench.at_start(setup_seeded(sheath, 53.3, 0), _WARM_START_DEG)
    run = run_homing(BenchServo(bench, None, step_s=cfg.sample_period_s), cfg, raise_errors=False)
    if run.error is not None and (isinstance(run.error, HomingInterrupted) or not isinstance(run.error, HomingError)):
        raise run.error  # Ctrl-C, SIGTERM/SIGHUP: not the warm-up's to swallow
    how = "done" if run.error is None else f"ended by {type(run.error).__name__}"
    return (
        f"homing state machine run once on the simulated bed ({len(run.rows)} samples, {how}, "
        f"{time.monotonic() - t0:.2f} s); no compiled kernels, no real-time options on this path"
    )


def _describe_sample(pos_u32: int, cur_u16: int) -> str:
    """The first status read, for the ``waiting`` stage: Present Position and Present Current decoded."""
    from trocar.devices import dynamixel as dx

    deg = math.degrees(dx.rad_from_ticks(dx.to_signed(int(pos_u32) & 0xFFFFFFFF, 32)))
    amps = dx.amps_from_current_raw(int(cur_u16) & 0xFFFF)
    return f"first status read: {deg:.2f} deg, {amps:.3f} A"


def _done(stages, text: str) -> None:
    """What the current stage found: added to its ``detail`` in the manifest (saved with the next stage) and
    said on the status line."""
    entry = stages.entered[-1]
    entry["detail"] = f"{entry['detail']}: {text}" if entry["detail"] else text
    stages.note(text)


def _not_found(exc, where: str, waited_s: float):
    """The bus error of ``connecting`` as one line: which servo, how long it was waited for, what to check."""
    text = str(exc)
    if any(w in text.lower() for w in ("busy", "in use", "locked", "exclusive")):
        check = "another process holds the bus: stop it first"
    elif "cannot open port" in text or "baud on port" in text:
        check = "check the device path, that the adapter is plugged in and that you may open it (the dialout group)"
    else:
        check = "check the servo's power, its id (--id), the bus's baud rate (--baud) and the cable"
    return type(exc)(f"{text} ({where}, after {waited_s:.2f} s connecting); {check}")


def home_servo(stages, drv_factory, config, *, log_path, pace: bool, warm_sheath: str, where: str):
    """One homing run through :data:`HOME_STAGES`; returns the :class:`~trocar.hardware.homing_run.HomingRun`.

    Parameters
    ----------
    stages : RunStages
        With ``names=HOME_STAGES``; its last stage, ``stopping``, is entered on every way out.
    drv_factory : callable() -> context manager of MX106Driver
        Opens the bus (``connecting``); leaving it switches the torque off and closes the port.
    config : HomingConfig
    log_path : Path
        The CSV log.
    pace : bool
        On the wall clock (:class:`~trocar.system.RealTimeExecutor`: hardware) or lockstep (the emulator).
    warm_sheath : str
        The simulated bed's sheath for ``warming``.
    where : str
        The servo, for the ``connecting`` line (``"MX-106 id 1 on /dev/ttyUSB0 at 1000000 baud"``).
    """
    from trocar.hardware.driver import DynamixelCommError
    from trocar.hardware.homing_run import DriverServo, run_homing

    stages.enter("warming")
    _done(stages, warm_up(config, warm_sheath))
    outcome = "homing done and settled; torque off and the port closed next"
    try:
        stages.enter("connecting", where)
        with contextlib.ExitStack() as bus:  # leaving it: torque off, port closed
            try:
                drv = bus.enter_context(drv_factory())
                drv.configure(goal_current_a=config.contact_current_a, watchdog_s=0.1)
            except DynamixelCommError as exc:
                raise _not_found(exc, where, stages.elapsed_s()) from exc
            _done(stages, f"model {drv.model_number}, firmware {drv.firmware_version}, configured, no hardware error")
            stages.enter("waiting")
            servo = StagedServo(DriverServo(drv), stages.enter, lambda text: _done(stages, text))
            try:
                return run_homing(servo, config, log_path=log_path, pace=pace, stop_on_signals=True)
            except BaseException as exc:
                outcome = f"{type(exc).__name__}: {exc}"
                outcome += "" if "torque switched off" in outcome else "; torque switched off"
                raise
            finally:
                stages.enter("stopping", outcome)
    except BaseException as exc:
        if stages.current != "stopping":  # failed before the run (the port, the configuration, the first read)
            stages.enter("stopping", f"{type(exc).__name__}: {exc}")
        raise
