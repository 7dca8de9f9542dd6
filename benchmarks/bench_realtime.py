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
        "lateness_median_ms": float(np.median(late)), "lateness_p99_ms": float(np.percentile(late, 99)),
        "lateness_p999_ms": float(np.percentile(late, 99.9)), "lateness_max_ms": float(late.max()),
        "overruns": None, "late_2ms_fraction": float(np.mean(late > 2.0)),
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
    row = {"config": config, "load": load, "duration_s": DURATION_S, "loadavg_1min": os.getloadavg()[0], "rt_applied": applied,
           **{k: st[k] for k in ("lateness_median_ms", "lateness_p99_ms", "lateness_p999_ms", "lateness_max_ms", "overruns", "late_2ms_fraction", "steal_ms")}}
    if "late_ticks" in st:
        row["late_ticks_with_steal"] = sum(1 for e in st["late_ticks"] if e["steal_ms"])
        row["late_ticks"] = len(st["late_ticks"])
    ROWS.append(row)
    assert st["lateness_max_ms"] is not None and math.isfinite(st["lateness_max_ms"])


def teardown_module(module):
    if not ROWS:
        return
    print(f"\nRealTimeExecutor alone, {RATE_HZ:g} Hz, {WORK_S * 1e3:g} ms work per tick, {DURATION_S:g} s per row")
    print(f"{'config':7s} {'load':7s} {'median':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>8s} {'>2ms %':>7s} {'overr':>6s} {'steal ms':>9s} {'loadavg':>7s}  applied")
    for r in ROWS:
        ov = "-" if r["overruns"] is None else str(r["overruns"])
        steal = "-" if r["steal_ms"] is None else f"{r['steal_ms']:.0f}"
        print(f"{r['config']:7s} {r['load']:7s} {r['lateness_median_ms']:8.3f} {r['lateness_p99_ms']:8.3f} {r['lateness_p999_ms']:8.3f} "
              f"{r['lateness_max_ms']:8.3f} {100 * r['late_2ms_fraction']:7.3f} {ov:>6s} {steal:>9s} {r['loadavg_1min']:7.2f}  {r['rt_applied']}")
    out = os.environ.get("TROCAR_RT_BENCH_JSON")
    if out:
        with open(out, "w") as f:
            json.dump(ROWS, f, indent=1)
