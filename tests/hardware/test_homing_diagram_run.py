"""``run_homing`` as a diagram (reader -> log -> machine -> writer -> supervisor) against a frozen copy
of the lockstep loop it replaced: the same servo calls, the same log rows, the same result and the
same error, bitwise, on successes, failures, a timeout and a lost bus; and the safety rules (torque
off on an error, a signal, a lost bus)."""

import math
import os
import signal
import time

import numpy as np
import pytest

from trocar.calibration.homing import (
    HomingConfig,
    HomingError,
    HomingSample,
    HomingStateMachine,
    ServoCommandInputs,
)
from trocar.devices import dynamixel as dx
from trocar.hardware.homing_run import (
    HomingInterrupted,
    HomingSupervisor,
    ServoReader,
    ServoWriter,
    SupervisorInputs,
    _raise_as_homing_error,
    read_log,
    run_homing,
)
from trocar.sim.homing.bench import (
    REPORT_CONTACT_CURRENT_A,
    BenchServo,
    TendonBench,
    setup_config,
)


def _legacy_run_homing(servo, config, *, max_time_s=60.0, settle_s=0.3):
    """The lockstep loop ``run_homing`` was before it became a diagram (frozen copy, pacing and log file
    left out): returns (result, rows, error)."""
    machine = HomingStateMachine(config)
    rows = []
    goal_raw = None
    err = None
    t0 = None
    try:
        t_done = None
        while True:
            try:
                t, pos_u32, cur_u16 = servo.read_raw()
            except HomingError:
                raise
            except Exception as exc:  # noqa: BLE001 - as the loop did
                _raise_as_homing_error(exc, t0)
            if t0 is None:
                t0 = t
            pos_ticks = dx.to_signed(pos_u32 & 0xFFFFFFFF, 32)
            if goal_raw is None:
                goal_raw = pos_u32 & 0xFFFFFFFF
            rows.append((round(t - t0, 6), pos_u32 & 0xFFFFFFFF, cur_u16 & 0xFFFF, goal_raw))
            if t_done is None:
                sample = HomingSample(t - t0, dx.rad_from_ticks(pos_ticks), dx.amps_from_current_raw(cur_u16 & 0xFFFF))
                cmd = machine.step(sample.time_s, sample)
                try:
                    g = servo.command(cmd)
                except Exception as exc:  # noqa: BLE001 - as the loop did
                    _raise_as_homing_error(exc, t0)
                if g is not None:
                    goal_raw = dx.to_unsigned(g, 32)
                if machine.state == "done":
                    t_done = t
            elif t - t_done >= settle_s:
                break
            if t - t0 > max_time_s:
                raise HomingError(
                    f"homing did not finish within {max_time_s} s (state {machine.state}, "
                    f"{len(machine.contacts)} contacts)"
                )
    except BaseException as exc:  # noqa: BLE001 - as the loop did
        err = exc
        servo.torque_off()
    return machine.result_, rows, err


class _Spy:
    """A servo that records every call made to it (and can fail the n-th read)."""

    def __init__(self, servo, fail_read=None, exc=None):
        self.servo, self.calls, self.fail_read, self.exc, self.reads = servo, [], fail_read, exc, 0

    def read_raw(self):
        self.reads += 1
        if self.reads == self.fail_read:
            self.calls.append(("read", "failed"))
            raise self.exc
        out = self.servo.read_raw()
        self.calls.append(("read", out))
        return out

    def command(self, cmd):
        g = self.servo.command(cmd)
        self.calls.append(("command", cmd.goal_position_rad, cmd.profile_velocity_rad_s, cmd.torque, cmd.done, g))
        return g

    def torque_off(self):
        self.calls.append(("torque_off",))
        self.servo.torque_off()


def _servo(sheath="straight", seed=0, start=10.0, method="baseline", **bench_changes):
    hc = HomingConfig(method=method, contact_current_a=REPORT_CONTACT_CURRENT_A[sheath])
    cfg = setup_config(sheath, 53.3, np.random.default_rng(seed), **bench_changes)
    b = TendonBench.at_start(cfg, start)
    b.goal_current_a = hc.contact_current_a
    return BenchServo(b, np.random.default_rng(seed + 100), hc.sample_period_s), hc


CASES = {
    "baseline-straight": {"sheath": "straight", "seed": 0, "start": 10.0, "method": "baseline"},
    "improved-sine": {"sheath": "sine", "seed": 1, "start": -20.0, "method": "improved"},
    "improved-half-sine-far": {"sheath": "half-sine", "seed": 5, "start": 40.0, "method": "improved"},
    "jammed": {"sheath": "straight", "seed": 2, "start": 0.0, "method": "improved", "jammed": True},
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("settle_s, max_time_s", [(0.3, 60.0), (0.0, 60.0), (0.3, 3.0)])
def test_the_diagram_makes_the_same_calls_rows_result_and_error_as_the_loop(case, settle_s, max_time_s):
    s_old, hc = _servo(**CASES[case])
    s_new, _ = _servo(**CASES[case])
    old, new = _Spy(s_old), _Spy(s_new)
    res_old, rows_old, err_old = _legacy_run_homing(old, hc, settle_s=settle_s, max_time_s=max_time_s)
    run = run_homing(new, hc, settle_s=settle_s, max_time_s=max_time_s, raise_errors=False)
    assert new.calls == old.calls  # every read and command, in the same order, with the same values
    assert run.rows == rows_old
    assert type(run.error) is type(err_old) and str(run.error) == str(err_old)
    assert (run.result is None) == (res_old is None)
    if res_old is not None:
        assert run.result.home_rad == res_old.home_rad and run.result.contacts == res_old.contacts
        assert run.result.duration_s == res_old.duration_s
    if case == "jammed" or max_time_s == 3.0:
        assert run.error is not None and new.calls[-1] == ("torque_off",)


@pytest.mark.parametrize("fail_read", [1, 40, 400])
def test_a_lost_bus_is_the_same_communication_error_and_torque_goes_off(fail_read):
    from trocar.calibration.homing import CommunicationTimeoutError
    from trocar.hardware.driver import DynamixelTimeoutError

    lost = DynamixelTimeoutError("no status packet: sync read of Realtime Tick..Present Position")
    s_old, hc = _servo()
    s_new, _ = _servo()
    old, new = _Spy(s_old, fail_read, lost), _Spy(s_new, fail_read, lost)
    _, rows_old, err_old = _legacy_run_homing(old, hc)
    run = run_homing(new, hc, raise_errors=False)
    assert isinstance(run.error, CommunicationTimeoutError) and str(run.error) == str(err_old)
    assert run.rows == rows_old and new.calls == old.calls and new.calls[-1] == ("torque_off",)
    assert not s_new.bench.torque_enabled


def test_a_failing_command_is_a_homing_error_and_torque_goes_off():
    from trocar.hardware.driver import DynamixelHardwareError

    servo, hc = _servo()
    spy = _Spy(servo)
    real = spy.command
    n = {"k": 0}

    def command(cmd):
        n["k"] += 1
        if n["k"] == 30:
            raise DynamixelHardwareError("servo id 1 reports Hardware Error Status 0x20 (overload error)")
        return real(cmd)

    spy.command = command
    with pytest.raises(HomingError, match=r"servo hardware error while homing: .*0x20"):
        run_homing(spy, hc)
    assert spy.calls[-1] == ("torque_off",) and not servo.bench.torque_enabled


def test_sigterm_while_homing_switches_the_torque_off_and_writes_the_log(tmp_path):
    servo, hc = _servo(method="improved")
    spy = _Spy(servo)
    real = spy.read_raw

    def read():
        if spy.reads == 200:
            os.kill(os.getpid(), signal.SIGTERM)
        return real()

    spy.read_raw = read
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(HomingInterrupted, match="SIGTERM"):
        run_homing(spy, hc, stop_on_signals=True, log_path=tmp_path / "log.csv")
    assert spy.calls[-1] == ("torque_off",) and not servo.bench.torque_enabled
    assert signal.getsignal(signal.SIGTERM) is before  # the previous handler is back
    assert 195 <= len(read_log(tmp_path / "log.csv")) <= 202


def test_ctrl_c_while_homing_switches_the_torque_off():
    servo, hc = _servo()
    spy = _Spy(servo, fail_read=100, exc=KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        run_homing(spy, hc)
    assert spy.calls[-1] == ("torque_off",) and not servo.bench.torque_enabled


def test_a_torque_off_that_fails_does_not_hide_the_error():
    servo, hc = _servo()
    spy = _Spy(servo, fail_read=10, exc=RuntimeError("boom"))

    def dead():
        raise OSError("port gone")

    spy.torque_off = dead
    with pytest.raises(RuntimeError, match="boom"):
        run_homing(spy, hc)


def test_paced_run_keeps_the_sample_period_on_the_real_time_executor():
    """Paced (``pace=True``): the diagram runs on :class:`~trocar.system.RealTimeExecutor`, one read per
    5 ms instant of the wall clock (never faster), and the run's timing is reported."""
    servo, hc = _servo()
    spy = _Spy(servo)
    t0 = time.monotonic()
    run = run_homing(spy, hc, pace=True, max_time_s=0.2, settle_s=0.0, raise_errors=False)
    elapsed = time.monotonic() - t0
    reads = sum(1 for c in spy.calls if c[0] == "read")
    assert isinstance(run.error, HomingError) and "did not finish within 0.2 s" in str(run.error)
    assert spy.calls[-1] == ("torque_off",) and not servo.bench.torque_enabled
    assert run.timing is not None and run.timing["ticks"] == reads
    assert reads >= 40  # the supervisor's 0.2 s on the bench's clock (one period per read)
    assert elapsed >= (reads - 1) * hc.sample_period_s  # never faster than the period (a loaded machine is slower)
    assert run_homing(_servo()[0], hc, max_time_s=0.2, raise_errors=False).timing is None  # simulated: no timing


def test_supervisor_settles_after_settle_s_and_times_out_after_max_time_s():
    sup = HomingSupervisor(settle_s=0.25, max_time_s=1.0)  # binary fractions: exact differences
    assert not sup.step(0.0, SupervisorInputs(0.0, 5.0, False)).settled
    s = sup.step(0.0, SupervisorInputs(0.5, 5.5, True))
    assert s.t_done_s == 5.5 and not s.settled
    assert not sup.step(0.0, SupervisorInputs(0.625, 5.625, True)).settled
    assert sup.step(0.0, SupervisorInputs(0.75, 5.75, True)).settled
    assert not sup.step(0.0, SupervisorInputs(2.0, 7.0, True)).timed_out  # settled: never timed out
    sup.reset()
    assert sup.step(0.0, SupervisorInputs(1.005, 6.0, False)).timed_out
    assert not HomingSupervisor().step(0.0, SupervisorInputs(math.nan, math.nan, False)).timed_out


def test_writer_sends_a_command_once_and_never_an_unstamped_one():
    from trocar.calibration.homing import HomingCommand

    servo, _ = _servo()
    spy = _Spy(servo)
    w = ServoWriter(spy)
    cmd = HomingCommand(goal_position_rad=3.0, profile_velocity_rad_s=1.0, torque=True, t_sample_s=0.0)
    out = w.step(0.0, ServoCommandInputs(cmd))
    assert out.goal_position_raw == dx.to_unsigned(dx.ticks_from_rad(3.0), 32) and out.t_sample_s == 0.0
    assert w.step(0.005, ServoCommandInputs(cmd)) is out  # held: not sent again
    w.step(0.01, ServoCommandInputs(HomingCommand(torque=False)))  # unstamped: never sent
    w.step(0.01, ServoCommandInputs(HomingCommand(torque=False, t_sample_s=math.nan)))  # NaN stamp: never sent
    assert [c[0] for c in spy.calls] == ["command"] and servo.bench.torque_enabled


def test_reader_refuses_a_servo_without_the_interface():
    from trocar.errors import ValidationError

    with pytest.raises(ValidationError, match="read_raw"):
        ServoReader(object(), 200.0)


def test_paced_homing_on_the_realtime_emulator_keeps_real_time_and_a_timeout_switches_the_torque_off():
    """The hardware path end to end (driver over the pty, the emulator's clock following the wall
    clock, RealTimeExecutor): the device time advances with the wall clock, and the supervisor's timeout
    stops the run with the torque off."""
    from trocar.hardware.driver import MX106Driver
    from trocar.hardware.emulator import MX106Emulator
    from trocar.hardware.homing_run import DriverServo

    cfg = setup_config("straight", 53.3, np.random.default_rng(3))
    hc = HomingConfig(method="improved", contact_current_a=1.2)
    with (
        MX106Emulator(TendonBench.at_start(cfg, 5.0), mode="realtime", rng=np.random.default_rng(1)) as emu,
        MX106Driver(emu.port_name) as d,
    ):
        d.configure(goal_current_a=1.2, watchdog_s=0.1)
        t0 = time.monotonic()
        run = run_homing(DriverServo(d), hc, pace=True, max_time_s=1.0, raise_errors=False)
        wall_s = time.monotonic() - t0
        assert not emu.torque_enabled
    assert isinstance(run.error, HomingError) and "did not finish within 1.0 s" in str(run.error)
    span_s = run.rows[-1][0] - run.rows[0][0]
    assert (
        span_s >= 1.0 - hc.sample_period_s
    )  # the timeout is on the servo's own clock (rows carry the device's Realtime Tick: within one period)
    assert wall_s >= 0.9 * span_s  # paced: not faster than the device's real time
    assert len(run.rows) <= span_s / hc.sample_period_s + 3  # at most one read per period (no burst beyond the grid)
