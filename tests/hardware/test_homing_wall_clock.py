"""``run_homing(pace=True)`` on :class:`~trocar.system.RealTimeExecutor`: a late tick's missed sample
instants are skipped, not made up, and that is what homing needs (``docs/homing.md``, "Missed ticks").

A servo read returns the present state; nothing on the bus can return the sample of an instant that has
passed. So a tick made up after a stall reads the present again: the catch-up policy (the retired
``PacedClock``'s, kept below as a contrast) puts a burst of samples of the present, stamped by the
Realtime Tick after the stall rather than at the instants they stand for, into the detector's
sample-count windows. The executor's policy reads once at the next instant and counts what it missed. Measured here on the realtime
emulator over the pty, with a step that stalls for three sample periods."""

import os
import signal
import time

import numpy as np
import pytest

from trocar.calibration.homing import CommunicationTimeoutError, HomingConfig, HomingError
from trocar.hardware.driver import DynamixelTimeoutError, MX106Driver
from trocar.hardware.emulator import MX106Emulator
from trocar.hardware.homing_run import DriverServo, HomingInterrupted, build_homing_diagram, run_homing
from trocar.sim.homing.bench import REPORT_CONTACT_CURRENT_A, BenchServo, TendonBench, setup_config
from trocar.system import SimulatedClock

T_S = 0.005  # the sample period (HomingConfig's default)


class _Stalling:
    """A servo whose reads numbered in ``stall_at`` (from 1) first sleep ``stall_s`` (a slow step: the
        scheduling delay), whose read ``fail_at`` raises ``exc`` or, with ``exc`` a signal number, has that
        signal sent to the process first; records the calls, and for each read the wall time it was called
    (``perf_counter``: the tick's start, the reader being the diagram's first block) and its device time."""

    def __init__(self, servo, stall_at=(), stall_s=3 * T_S, fail_at=None, exc=None):
        self.servo, self.stall_at, self.stall_s = servo, set(stall_at), stall_s
        self.fail_at, self.exc = fail_at, exc
        self.reads, self.calls, self.t_dev, self.t_called = 0, [], [], []

    def read_raw(self):
        self.reads += 1
        self.t_called.append(time.perf_counter())
        if self.reads in self.stall_at:
            time.sleep(self.stall_s)
        if self.reads == self.fail_at:
            if isinstance(self.exc, signal.Signals):
                os.kill(os.getpid(), self.exc)  # handled in the main thread before the read below
            else:
                raise self.exc
        out = self.servo.read_raw()
        self.calls.append("read")
        self.t_dev.append(out[0])
        return out

    def command(self, cmd):
        self.calls.append("command")
        return self.servo.command(cmd)

    def torque_off(self):
        self.calls.append("torque_off")
        self.servo.torque_off()


def _catch_up_run(diagram, duration_s, until):
    """The retired policy, as a contrast: the simulated clock's ticks held to a wall-clock grid whose
    deadlines never move, so the ticks a stall made late run back to back until the grid is caught up."""
    clock = SimulatedClock(diagram, 1.0 / T_S)
    deadline = time.monotonic()
    for k in range(int(round(duration_s / T_S))):
        if k:
            deadline += T_S
            if deadline > time.monotonic():
                time.sleep(deadline - time.monotonic())
        clock.tick()
        if until(clock.t, diagram):
            break


def _realtime_emulator(seed=3, start_deg=5.0):
    cfg = setup_config("straight", 53.3, np.random.default_rng(seed))
    return MX106Emulator(TendonBench.at_start(cfg, start_deg), mode="realtime", rng=np.random.default_rng(1))


def _min_span_s(t, n):
    """The shortest device-time span of ``n`` consecutive reads."""
    t = np.asarray(t)
    return float(np.min(t[n - 1 :] - t[: len(t) - n + 1]))


def test_a_stall_of_three_periods_is_skipped_and_counted_not_made_up_in_a_burst():
    hc = HomingConfig(method="improved", contact_current_a=1.2)
    runs = {}
    for policy in ("skip", "catch_up"):
        with _realtime_emulator() as emu, MX106Driver(emu.port_name) as d:
            d.configure(goal_current_a=1.2, watchdog_s=0.1)
            servo = _Stalling(DriverServo(d), stall_at=(60,))
            if policy == "skip":
                run = run_homing(servo, hc, pace=True, max_time_s=0.5, settle_s=0.0, raise_errors=False)
                assert isinstance(run.error, HomingError) and "did not finish within 0.5 s" in str(run.error)
                runs[policy] = (servo, run.timing)
            else:
                dg = build_homing_diagram(servo, hc, settle_s=0.0, max_time_s=0.5)
                _catch_up_run(dg, 0.6, lambda t, d: d.output("supervisor").timed_out)
                runs[policy] = (servo, None)
            assert not emu.torque_enabled or policy == "catch_up"
    skip, timing = runs["skip"]
    burst, _ = runs["catch_up"]
    # skipped: the stall (read 60) shows as a gap in the samples' own times (the Realtime Tick); its two
    # missed instants (and any the machine's load added) are counted; the third is served, late
    assert skip.t_dev[59] - skip.t_dev[58] >= 3 * T_S
    assert timing["overruns"] >= 1 and timing["skipped_instants"] >= 2
    assert timing["lateness_max_ms"] >= 2 * T_S * 1e3 and timing["ticks"] == skip.reads
    # never a burst: three consecutive ticks serve three distinct instants, so start more than a period apart
    called = np.asarray(skip.t_called)
    assert np.min(called[2:] - called[:-2]) > T_S - 5e-4
    # made up (the contrast): the reads for the two instants that passed during the stall come after it,
    # stamped no earlier than the stalled read itself: the present read again, not the instants missed
    assert min(burst.t_dev[60:62]) >= burst.t_dev[59]
    # skipped and counted: one read per instant served, the missed ones counted, so together they are the
    # instants of the run's span (the Realtime Tick's 1 ms rounding and the first and last instant: within 2)
    assert abs(skip.reads - 1 + timing["skipped_instants"] - (skip.t_dev[-1] - skip.t_dev[0]) / T_S) <= 2
    # commands follow their sample: never two without a read between (no burst of goals either way)
    for servo in (skip, burst):
        assert "command,command" not in ",".join(servo.calls)


@pytest.mark.slow
def test_homing_on_the_realtime_emulator_with_repeated_stalls_still_finds_the_home():
    """A whole homing (improved, one pair of contacts, about 7 s of real time) with a three-period stall
    every 197 reads, on top of the overruns of its own contact fits (up to about 40 ms on 2 loaded cores):
    the executor skips and counts the missed instants, and the home is as right as usual (within 0.05 deg
    in 6 of 6 runs, docs/homing.md). The bus watchdog is off here: a loaded test machine can stall a tick
    past its 100 ms, which trips it on the emulator as on a servo, and that is not what is tested."""
    hc = HomingConfig(method="improved", contact_current_a=1.2, pairs=1)
    stalls = range(197, 3000, 197)
    with _realtime_emulator(seed=3, start_deg=5.0) as emu, MX106Driver(emu.port_name) as d:
        d.configure(goal_current_a=1.2, watchdog_s=None)
        servo = _Stalling(DriverServo(d), stall_at=stalls)
        run = run_homing(servo, hc, pace=True)
        true_home_deg = emu.true_home_deg()
    n_stalls = sum(1 for k in stalls if k <= servo.reads)
    assert n_stalls >= 5
    assert run.timing["skipped_instants"] >= 2 * n_stalls and run.timing["overruns"] >= n_stalls
    assert run.timing["ticks"] == servo.reads == len(run.rows)
    assert abs(run.result.home_deg - true_home_deg) < 0.15
    assert "command,command" not in ",".join(servo.calls)


def _bench(method="baseline", seed=0, start=10.0):
    hc = HomingConfig(method=method, contact_current_a=REPORT_CONTACT_CURRENT_A["straight"])
    cfg = setup_config("straight", 53.3, np.random.default_rng(seed))
    b = TendonBench.at_start(cfg, start)
    b.goal_current_a = hc.contact_current_a
    return BenchServo(b, np.random.default_rng(seed + 100), hc.sample_period_s), hc


def test_on_the_wall_clock_a_servo_whose_clock_is_per_read_sees_what_the_simulated_clock_gives_it():
    """The bench servo's clock advances per read, so the executor swap changes when the blocks run, not
    what they do: the same calls, rows and error as under the simulated clock, up to a lost bus."""
    lost = DynamixelTimeoutError("no status packet: sync read of Realtime Tick..Present Position")
    out = {}
    for pace in (False, True):
        servo, hc = _bench()
        spy = _Stalling(servo, fail_at=300, exc=lost)
        run = run_homing(spy, hc, pace=pace, raise_errors=False)
        out[pace] = (spy.calls, spy.t_dev, run.rows, str(run.error), type(run.error))
        assert spy.calls[-1] == "torque_off" and not servo.bench.torque_enabled
    assert out[True] == out[False] and out[True][4] is CommunicationTimeoutError


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_executor_at_the_end_of_its_tick_then_torque_off_and_the_log(tmp_path, sig):
    """With ``stop_on_signals`` the executor takes SIGINT and SIGTERM: the tick the signal arrived in is
    finished (its read made and logged, no bus transaction cut in half), then the run raises the error
    the signal means (Ctrl-C: ``KeyboardInterrupt``; SIGTERM: :class:`HomingInterrupted`) through the
    torque-off, and every handler is put back."""
    servo, hc = _bench(method="improved")
    spy = _Stalling(servo, fail_at=100, exc=sig)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    expected = HomingInterrupted if sig == signal.SIGTERM else KeyboardInterrupt
    with pytest.raises(expected, match="SIGTERM; torque switched off" if sig == signal.SIGTERM else None):
        run_homing(spy, hc, pace=True, stop_on_signals=True, log_path=tmp_path / "log.csv")
    assert spy.calls[-1] == "torque_off" and not servo.bench.torque_enabled
    assert spy.calls.count("read") == 100
    assert len((tmp_path / "log.csv").read_text().splitlines()) == 1 + 100
    assert {s: signal.getsignal(s) for s in before} == before
