"""RealTimeExecutor: the executor rules on the wall clock (same steps as SimulatedClock, modulo lateness),
an event-driven system stepped on an fd's arrival, overruns skipped (never burst), the stats' keys,
real-time options reported, a clean stop. No timing is asserted (any machine, any load)."""

import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.system import (
    TIMING_KEYS,
    DiagramBuilder,
    ExternalSource,
    LeafSystem,
    RealTimeExecutor,
    Record,
    Recorder,
    SimulatedClock,
)


@dataclass(frozen=True)
class Count(Record):
    n: int


@dataclass(frozen=True)
class CountIn(Record):
    n: int


class Counter(LeafSystem):
    """A periodic source that counts its steps."""

    Outputs = Count

    def __init__(self, rate_hz):
        self.rate_hz = rate_hz
        self.k = 0

    def initial_output(self):
        return Count(-1)

    def reset(self):
        self.k = 0

    def step(self, t, inputs):
        self.k += 1
        return Count(self.k)


class Doubler(LeafSystem):
    """Event-driven: 2 n of its source, on each new sample."""

    Inputs = CountIn
    Outputs = Count
    rate_hz = None

    def initial_output(self):
        return Count(0)

    def reset(self):
        pass

    def step(self, t, inputs):
        return Count(2 * inputs.n)


class Slow(LeafSystem):
    """A periodic system whose steps take ``work_s`` of wall time at the listed step numbers."""

    Outputs = Count

    def __init__(self, rate_hz, slow_steps, work_s):
        self.rate_hz, self.slow_steps, self.work_s = rate_hz, set(slow_steps), work_s
        self.k = 0

    def initial_output(self):
        return Count(0)

    def reset(self):
        self.k = 0

    def step(self, t, inputs):
        self.k += 1
        if self.k in self.slow_steps:
            t_end = time.perf_counter() + self.work_s
            while time.perf_counter() < t_end:
                pass
        return Count(self.k)


def small_diagram():
    b = DiagramBuilder()
    b.add("fast", Counter(100.0))
    b.add("slow", Counter(25.0))
    b.add("double", Doubler())
    b.add("log_fast", Recorder({"n": int}, rate_hz=50.0))
    b.add("log_double", Recorder({"n": int}))
    b.connect("fast.n", "log_fast.n")
    b.connect("slow.n", "double.n")
    b.connect("double.n", "log_double.n")
    return b.build()


def _nominal_of(ex, times):
    """Map each step time to the nominal instant of the tick it was taken in."""
    log = ex.tick_log
    by_t = {round(n + l, 12): n for n, l in zip(log["nominal_s"], log["lateness_s"])}
    return [by_t[round(t, 12)] for t in times]


def test_same_steps_as_the_simulated_clock_modulo_lateness():
    d_sim, d_rt = small_diagram(), small_diagram()
    SimulatedClock(d_sim).run(0.3)
    ex = RealTimeExecutor(d_rt, handle_signals=False)
    ex.run(0.3)
    st = ex.stats()
    log = ex.tick_log
    # every tick's time is its nominal instant plus its (non-negative) lateness
    assert np.all(log["lateness_s"] >= 0.0)
    sim_log, rt_log = d_sim.system("log_fast").columns(), d_rt.system("log_fast").columns()
    sim_dbl, rt_dbl = d_sim.system("log_double").columns(), d_rt.system("log_double").columns()
    sim_inst = [round(t, 9) for t in sim_log["t_s"]]
    rt_inst = [round(t, 9) for t in _nominal_of(ex, rt_log["t_s"])]
    if st["skipped_instants"] == 0:  # the usual case: exactly the same steps at the same instants
        assert rt_inst == sim_inst
        assert rt_log["n"] == sim_log["n"]
        assert rt_dbl["n"] == sim_dbl["n"]
        assert [round(t, 9) for t in _nominal_of(ex, rt_dbl["t_s"])] == [round(t, 9) for t in sim_dbl["t_s"]]
        for name in d_sim.names:
            assert d_rt.steps_of(name) == d_sim.steps_of(name), name
    else:  # a stalled host: a subset of the instants, each at most once, the missed ones counted
        assert set(rt_inst) <= set(sim_inst) and len(set(rt_inst)) == len(rt_inst)
        assert st["overruns"] >= 1
    # an event-driven system steps in the same tick as its source
    assert d_rt.steps_of("double") == d_rt.steps_of("slow")
    assert all(abs(n * 25.0 - round(n * 25.0)) < 1e-6 for n in _nominal_of(ex, rt_dbl["t_s"]))  # at 'slow's instants


@dataclass(frozen=True)
class Sample(Record):
    value: float
    t_sample_s: float


@dataclass(frozen=True)
class SampleIn(Record):
    value: float
    t_sample_s: float


class Echo(LeafSystem):
    """Event-driven: logs (step time, value) of each sample it reads."""

    Inputs = SampleIn
    Outputs = Sample
    rate_hz = None

    def __init__(self):
        self.seen = []

    def initial_output(self):
        return Sample(math.nan, -math.inf)

    def reset(self):
        self.seen = []

    def step(self, t, inputs):
        self.seen.append((t, inputs.value, inputs.t_sample_s))
        return Sample(inputs.value, inputs.t_sample_s)


def test_event_driven_system_steps_on_an_fds_arrival_not_at_the_next_tick():
    b = DiagramBuilder()
    b.add("clock", Counter(10.0))  # ticks every 100 ms: an arrival between ticks must not wait for one
    b.add("rx", ExternalSource(Sample(math.nan, -math.inf)))
    b.add("echo", Echo())
    b.connect("rx", "echo")
    d = b.build()
    r, w = socket.socketpair()
    r.setblocking(False)
    ex = RealTimeExecutor(d, handle_signals=False)
    arrivals = []

    def on_readable(t):
        data = r.recv(4096)
        for byte in data:
            arrivals.append(t)
            d.inject("rx", t, Sample(float(byte), t))

    ex.add_reader(r, on_readable)
    sent = []

    def send_later():
        for k in range(3):
            time.sleep(0.035)
            sent.append(time.perf_counter())
            w.send(bytes([k + 1]))

    th = threading.Thread(target=send_later)
    th.start()
    ex.run(0.25)
    th.join()
    seen = d.system("echo").seen
    assert [v for _, v, _ in seen] == [1.0, 2.0, 3.0]
    ticks = set(np.round(ex.tick_log["nominal_s"] + ex.tick_log["lateness_s"], 12))
    for t, _, t_sample in seen:
        assert t == t_sample  # stepped in the arrival's own round, at its time
        assert round(t, 12) not in ticks  # not at a periodic tick
    assert ex.stats()["event_rounds"] >= 3
    r.close()
    w.close()


@pytest.mark.parametrize("each", [True, False])
def test_executor_inject_handles_each_sample_diagram_inject_keeps_the_latest(each):
    b = DiagramBuilder()
    b.add("rx", ExternalSource(Sample(math.nan, -math.inf)))
    b.add("echo", Echo())
    b.connect("rx", "echo")
    d = b.build()
    r, w = socket.socketpair()
    r.setblocking(False)
    ex = RealTimeExecutor(d, handle_signals=False)

    def on_readable(t):
        for byte in r.recv(64):  # three samples in one read
            (ex.inject if each else d.inject)("rx", t, Sample(float(byte), t))
        ex.stop("read")

    ex.add_reader(r, on_readable)
    w.send(b"\x01\x02\x03")
    ex.run(5.0)
    assert [v for _, v, _ in d.system("echo").seen] == ([1.0, 2.0, 3.0] if each else [3.0])
    r.close()
    w.close()


def test_poller_fds_are_asked_each_round():
    b = DiagramBuilder()
    b.add("rx", ExternalSource(Sample(math.nan, -math.inf)))
    b.add("echo", Echo())
    b.connect("rx", "echo")
    d = b.build()
    r, w = socket.socketpair()
    r.setblocking(False)
    ex = RealTimeExecutor(d, handle_signals=False)
    asked = []

    def fds():
        asked.append(1)
        return [r.fileno()]

    def ready(t):
        for byte in r.recv(64):
            d.inject("rx", t, Sample(float(byte), t))
        ex.stop("got it")

    ex.add_poller(fds, ready)
    w.send(b"\x07")
    ex.run(1.0)
    assert ex.stop_reason == "got it"
    assert [v for _, v, _ in d.system("echo").seen] == [7.0]
    assert asked
    r.close()
    w.close()


def test_periodic_poller_is_called_readable_or_not():
    b = DiagramBuilder()
    b.add("fast", Counter(100.0))
    d = b.build()
    ex = RealTimeExecutor(d, handle_signals=False)
    calls = []
    ex.add_poller(list, calls.append, every_s=0.02)
    ex.run(0.2)
    assert 2 <= len(calls) <= 11  # never more often than every 20 ms (0.2 s / 20 ms + the call at 0)
    assert np.all(np.diff(calls) >= 0.02 - 1e-9)
    with pytest.raises(ValidationError, match="every_s"):
        ex.add_poller(list, calls.append, every_s=0.0)


def test_until_is_checked_after_event_rounds_too():
    b = DiagramBuilder()
    b.add("rx", ExternalSource(Sample(math.nan, -math.inf)))
    b.add("echo", Echo())
    b.connect("rx", "echo")
    d = b.build()
    r, w = socket.socketpair()
    r.setblocking(False)
    ex = RealTimeExecutor(d, handle_signals=False)

    def on_readable(t):
        for byte in r.recv(64):
            d.inject("rx", t, Sample(float(byte), t))

    ex.add_reader(r, on_readable)
    w.send(b"\x01")
    ex.run(30.0, until=lambda t, dg: dg.steps_of("echo") >= 1)  # an event-only diagram: no tick ever checks until
    assert ex.stop_reason == "until" and d.steps_of("echo") == 1
    r.close()
    w.close()


def test_overrun_is_skipped_never_burst():
    b = DiagramBuilder()
    b.add("slow", Slow(100.0, slow_steps={3}, work_s=0.055))  # step 3 takes 5.5 periods
    d = b.build()
    ex = RealTimeExecutor(d, handle_signals=False)
    ex.run(0.2)
    st = ex.stats()
    log = ex.tick_log
    # the instants after the slow step were skipped: fewer steps than instants, and no two ticks
    # closer than the period's worth of instants (no catch-up burst)
    n_instants = 20
    assert d.steps_of("slow") <= n_instants - 4
    assert st["overruns"] >= 1 and st["skipped_instants"] >= 4  # 0.04-0.07 s at least: the slow step ran 0.02-0.075 s
    assert d.steps_of("slow") + st["skipped_instants"] == n_instants
    nominal = log["nominal_s"]
    assert np.all(np.diff(nominal) > 0.0099)  # each instant served at most once, in order
    assert st["lateness_max_ms"] > 40.0  # the tick after the slow step really was late (physics, not timing)


def test_stats_keys_and_rt_options_reported():
    b = DiagramBuilder()
    b.add("fast", Counter(500.0))
    d = b.build()
    ex = RealTimeExecutor(d, handle_signals=False, sched_fifo_priority=10, cpu=0, mlockall=True, gc_freeze=True)
    ex.run(0.1)
    st = ex.stats()
    assert tuple(st) == TIMING_KEYS
    for key in (
        "lateness_median_ms",
        "lateness_p99_ms",
        "lateness_p999_ms",
        "lateness_max_ms",
        "overruns",
        "late_2ms_fraction",
    ):
        assert st[key] is not None
    assert st["lateness_median_ms"] <= st["lateness_p99_ms"] <= st["lateness_p999_ms"] <= st["lateness_max_ms"]
    assert 0.0 <= st["late_2ms_fraction"] <= 1.0
    assert st["ticks"] == d.steps_of("fast")
    for opt in ("sched_fifo", "affinity", "mlockall", "gc_freeze"):
        assert isinstance(st["rt_options"][opt]["applied"], bool)  # applied or refused, never raised
    assert st["rt_options"]["gc_freeze"]["applied"]
    # the options are reverted after the run
    assert os.sched_getscheduler(0) != os.SCHED_FIFO
    if os.path.exists("/proc/stat"):
        assert st["steal_ms"] is not None and st["steal_ms"] >= 0.0


def test_realtime_options_applied_before_the_run_stay_through_it_until_released():
    # apply_realtime() before run() (trocar live: before the robot is enabled, mlockall stalls the process):
    # run() neither applies them again nor puts them back; release_realtime() does
    import gc

    b = DiagramBuilder()
    b.add("fast", Counter(500.0))
    ex = RealTimeExecutor(b.build(), handle_signals=False, gc_freeze=True, sched_fifo_priority=10)
    frozen_before = gc.get_freeze_count()
    opts = ex.apply_realtime()
    assert opts["gc_freeze"]["applied"] and ex.apply_realtime() is opts  # idempotent
    fifo = opts["sched_fifo"]["applied"]
    ex.run(0.05)
    assert ex.stats()["rt_options"] is opts
    assert gc.get_freeze_count() >= frozen_before  # still frozen after the run
    if fifo:
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
    ex.release_realtime()
    ex.release_realtime()
    assert os.sched_getscheduler(0) != os.SCHED_FIFO
    assert gc.get_freeze_count() == 0


def test_until_and_stop_and_continuation():
    b = DiagramBuilder()
    b.add("fast", Counter(200.0))
    d = b.build()
    ex = RealTimeExecutor(d, handle_signals=False)
    t = ex.run(math.inf, until=lambda t, dg: dg.output("fast").n >= 5)
    assert ex.stop_reason == "until" and d.output("fast").n == 5
    t2 = ex.run(0.05)  # continues the clock
    assert t2 > t and ex.stop_reason == "duration"
    assert d.steps_of("fast") == len(ex.tick_log["nominal_s"])


def test_bad_arguments_name_the_argument():
    d = small_diagram()
    with pytest.raises(ValidationError, match="sched_fifo_priority"):
        RealTimeExecutor(d, sched_fifo_priority=0)
    with pytest.raises(ValidationError, match="cpu"):
        RealTimeExecutor(d, cpu=10_000)
    with pytest.raises(ValidationError, match="duration_s"):
        RealTimeExecutor(d).run(-1.0)


def test_sigterm_stops_the_run_cleanly_and_the_finally_block_runs(tmp_path):
    script = textwrap.dedent(
        """
        import math, sys
        from dataclasses import dataclass
        from trocar.system import DiagramBuilder, LeafSystem, RealTimeExecutor, Record

        @dataclass(frozen=True)
        class C(Record):
            n: int

        class K(LeafSystem):
            Outputs = C
            rate_hz = 100.0
            def initial_output(self): return C(0)
            def reset(self): pass
            def step(self, t, i): return C(1)

        b = DiagramBuilder(); b.add("k", K()); ex = RealTimeExecutor(b.build())
        print("ready", flush=True)
        try:
            ex.run(math.inf)
        finally:
            print("disabled", ex.stop_reason, flush=True)
        """
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=20)
    assert p.returncode == 0
    assert out.strip() == "disabled SIGTERM"
