"""The wall-clock executor alone at 500 Hz: lateness with and without SCHED_FIFO, idle and with one core loaded.

Run: ``.venv/bin/python -m pytest benchmarks/bench_realtime.py -q -s`` (short: 3 s per configuration);
``TROCAR_RT_BENCH_S=60`` gives the 60 s runs of ``docs/live.md``. Prints one row per configuration and writes
them as JSON to ``TROCAR_RT_BENCH_JSON`` if set.

Each configuration runs a diagram of one 500 Hz system doing 0.1 ms of work per tick (a busy wait on
``time.perf_counter``: the per-tick numpy work of the measurements in ``docs/live.md``) under
:class:`~trocar.system.RealTimeExecutor`:

- ``plain``: the executor's sleep-then-spin (0.3 ms), ``SCHED_OTHER``, no pinning;
- ``fifo``: the same plus ``SCHED_FIFO`` priority 50, pinned to CPU 0, ``mlockall``, ``gc.freeze()``;

beside the reference, a naive loop that ``time.sleep``s until each instant (no spin, no select).

Input latency: another process sends a 100-byte message at 144 Hz over loopback TCP, stamped with
``time.monotonic()`` (a system-wide clock); the latency is from that stamp to the step of the system
that consumes the sample. ``event``: the socket is registered with ``add_reader`` and the sample is
injected into an event-driven consumer as it arrives (the executor waits in ``select`` during its
sleep); ``per_tick``: the reference, a 500 Hz system that reads the socket once per tick. Both under
``SCHED_FIFO`` with the same 500 Hz work.
"loaded" starts a busy subprocess (``while True: pass``, not pinned) for the run: one of the two
cores is taken. Goals (``docs/live.md``): p99 lateness <= 0.5 ms and at most 0.5 % of ticks later than
2 ms on the idle machine. Nothing here asserts a timing; the numbers are printed.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest

from trocar.system import (
    DiagramBuilder,
    LeafSystem,
    RealTimeExecutor,
    Record,
    read_steal_ticks,
)

DURATION_S = float(os.environ.get("TROCAR_RT_BENCH_S", "3"))
RATE_HZ = 500.0
WORK_S = 1e-4
ROWS: list[dict] = []


@dataclass(frozen=True)
class Tick(Record):
    n: int


class Work(LeafSystem):
    Outputs = Tick
    rate_hz = RATE_HZ

    def __init__(self):
        self.k = 0

    def initial_output(self):
        return Tick(0)

    def reset(self):
        self.k = 0

    def step(self, t, inputs):
        end = time.perf_counter() + WORK_S
        while time.perf_counter() < end:
            pass
        self.k += 1
        return Tick(self.k)


def _busy():
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def _naive(duration_s: float) -> dict:
    """The reference: sleep until each instant with time.sleep, then work."""
    steal0 = read_steal_ticks()
    n = int(duration_s * RATE_HZ)
    late = np.empty(n)
    t0 = time.perf_counter()
    for k in range(n):
        due = t0 + k / RATE_HZ
        left = due - time.perf_counter()
        if left > 0:
            time.sleep(left)
        late[k] = time.perf_counter() - due
        end = time.perf_counter() + WORK_S
        while time.perf_counter() < end:
            pass
    steal1 = read_steal_ticks()
    late *= 1e3
    hz = os.sysconf("SC_CLK_TCK")
    return {
        "lateness_median_ms": float(np.median(late)),
        "lateness_p99_ms": float(np.percentile(late, 99)),
        "lateness_p999_ms": float(np.percentile(late, 99.9)),
        "lateness_max_ms": float(late.max()),
        "overruns": None,
        "late_2ms_fraction": float(np.mean(late > 2.0)),
        "steal_ms": None if not (steal0 and steal1) else 1e3 * sum(steal1[c] - steal0[c] for c in steal1) / hz,
    }


def _executor(duration_s: float, fifo: bool) -> dict:
    b = DiagramBuilder()
    b.add("work", Work())
    kw = dict(sched_fifo_priority=50, cpu=0, mlockall=True, gc_freeze=True) if fifo else {}
    ex = RealTimeExecutor(b.build(), handle_signals=False, **kw)
    ex.run(duration_s)
    return ex.stats()


@pytest.mark.parametrize("load", ["idle", "loaded"])
@pytest.mark.parametrize("config", ["naive", "plain", "fifo"])
def test_executor_500hz(config, load):
    busy = _busy() if load == "loaded" else None
    try:
        time.sleep(0.2 if busy else 0.0)
        st = _naive(DURATION_S) if config == "naive" else _executor(DURATION_S, config == "fifo")
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    applied = ",".join(k for k, v in st.get("rt_options", {}).items() if v.get("applied")) or "-"
    row = {
        "config": config,
        "load": load,
        "duration_s": DURATION_S,
        "loadavg_1min": os.getloadavg()[0],
        "rt_applied": applied,
        **{
            k: st[k]
            for k in (
                "lateness_median_ms",
                "lateness_p99_ms",
                "lateness_p999_ms",
                "lateness_max_ms",
                "overruns",
                "late_2ms_fraction",
                "steal_ms",
            )
        },
    }
    if "late_ticks" in st:
        row["late_ticks_with_steal"] = sum(1 for e in st["late_ticks"] if e["steal_ms"])
        row["late_ticks"] = len(st["late_ticks"])
    ROWS.append(row)
    assert st["lateness_max_ms"] is not None and math.isfinite(st["lateness_max_ms"])


def teardown_module(module):
    if ROWS:
        _print_rows()
    _print_latency_and_json()


def _print_rows():
    print(f"\nRealTimeExecutor alone, {RATE_HZ:g} Hz, {WORK_S * 1e3:g} ms work per tick, {DURATION_S:g} s per row")
    print(
        f"{'config':7s} {'load':7s} {'median':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>8s} {'>2ms %':>7s} {'overr':>6s} "
        f"{'steal ms':>9s} {'loadavg':>7s}  applied"
    )
    for r in ROWS:
        ov = "-" if r["overruns"] is None else str(r["overruns"])
        steal = "-" if r["steal_ms"] is None else f"{r['steal_ms']:.0f}"
        print(
            f"{r['config']:7s} {r['load']:7s} {r['lateness_median_ms']:8.3f} {r['lateness_p99_ms']:8.3f} "
            f"{r['lateness_p999_ms']:8.3f} "
            f"{r['lateness_max_ms']:8.3f} {100 * r['late_2ms_fraction']:7.3f} {ov:>6s} {steal:>9s} "
            f"{r['loadavg_1min']:7.2f}  {r['rt_applied']}"
        )


def _print_latency_and_json():
    if LAT_ROWS:
        print(
            "\nInput latency, 144 Hz messages of 100 bytes over loopback TCP from another process (send -> the "
            "consumer's step), "
            f"executor at 500 Hz with SCHED_FIFO, {DURATION_S:g} s"
        )
        for r in LAT_ROWS:
            print(
                f"{r['mode']:9s} {r['messages']:6d}/{r['sent']:<6d} median {r['median_ms']:.3f} ms  p99 "
                f"{r['p99_ms']:.3f} ms  max {r['max_ms']:.3f} ms"
            )
    out = os.environ.get("TROCAR_RT_BENCH_JSON")
    if out:
        with open(out, "w") as f:
            json.dump({"lateness": ROWS, "input_latency": LAT_ROWS}, f, indent=1)


# ---------------------------------------------------------------------- input latency: event-driven vs read per tick

_SENDER = r"""
import socket, struct, sys, time
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
rate, n = float(sys.argv[2]), int(sys.argv[3])
t0 = time.monotonic() + 0.2
for k in range(n):
    due = t0 + k / rate
    while time.monotonic() < due:
        time.sleep(max(0.0, min(0.001, due - time.monotonic() - 0.0003)))
    s.sendall(struct.pack(">d", time.monotonic()) + bytes(92))
time.sleep(0.2)
s.close()
"""
_MSG = 100
LAT_ROWS: list[dict] = []


@dataclass(frozen=True)
class Arrival(Record):
    t_send_mono_s: float


@dataclass(frozen=True)
class ArrivalIn(Record):
    t_send_mono_s: float


class Consumer(LeafSystem):
    """Event-driven: the latency from the sender's send to this step (the controller's view of a sample)."""

    Inputs = ArrivalIn
    Outputs = Tick
    rate_hz = None

    def __init__(self):
        self.latency_s: list[float] = []

    def initial_output(self):
        return Tick(0)

    def reset(self):
        self.latency_s = []

    def step(self, t, inputs):
        self.latency_s.append(time.monotonic() - inputs.t_send_mono_s)
        return Tick(len(self.latency_s))


class TickReader(LeafSystem):
    """The reference: a 500 Hz system that reads the socket once per tick (I/O in a step: a benchmark only)."""

    Outputs = Arrival
    rate_hz = RATE_HZ

    def __init__(self, conn, consumer):
        self.conn, self.consumer, self.buf = conn, consumer, b""

    def initial_output(self):
        return Arrival(math.nan)

    def reset(self):
        self.buf = b""

    def step(self, t, inputs):
        try:
            self.buf += self.conn.recv(65536)
        except BlockingIOError:
            pass
        while len(self.buf) >= _MSG:
            (ts,) = __import__("struct").unpack(">d", self.buf[:8])
            self.buf = self.buf[_MSG:]
            self.consumer.latency_s.append(time.monotonic() - ts)
        return Arrival(math.nan)


@pytest.mark.parametrize("mode", ["event", "per_tick"])
def test_input_latency_event_driven_vs_read_per_tick(mode):
    import socket
    import struct

    rate = 144.0
    n = int(DURATION_S * rate)
    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    lst.listen(1)
    sender = subprocess.Popen([sys.executable, "-c", _SENDER, str(lst.getsockname()[1]), str(rate), str(n)])
    conn, _ = lst.accept()
    conn.setblocking(False)
    consumer = Consumer()
    b = DiagramBuilder()
    b.add("work", Work())
    if mode == "event":
        from trocar.system import ExternalSource

        b.add("rx", ExternalSource(Arrival(math.nan)))
        b.add("consumer", consumer)
        b.connect("rx", "consumer")
    else:
        b.add("reader", TickReader(conn, consumer))
    d = b.build()
    ex = RealTimeExecutor(d, handle_signals=False, sched_fifo_priority=50, cpu=0, mlockall=True, gc_freeze=True)
    buf = bytearray()

    def on_readable(t):
        data = conn.recv(65536)
        buf.extend(data)
        while len(buf) >= _MSG:
            (ts,) = struct.unpack(">d", bytes(buf[:8]))
            del buf[:_MSG]
            ex.inject("rx", t, Arrival(ts))  # each sample on its own (two in one read would otherwise coalesce)
        if not data:
            ex.remove_reader(conn)

    if mode == "event":
        ex.add_reader(conn, on_readable)
    ex.run(
        DURATION_S + 30.0, until=lambda t, dg: sender.poll() is not None
    )  # until the sender has sent everything and closed
    sender.wait(timeout=30)
    conn.close()
    lst.close()
    lat = np.array(consumer.latency_s) * 1e3
    LAT_ROWS.append(
        {
            "mode": mode,
            "messages": int(lat.size),
            "sent": n,
            "median_ms": float(np.median(lat)),
            "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max()),
        }
    )
    assert lat.size > 0
