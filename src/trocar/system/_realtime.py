"""The wall-clock executor: a diagram run against ``time.perf_counter``, beside the simulated clock.

:class:`RealTimeExecutor` obeys the rules every executor obeys (:mod:`trocar.system._executor`): a
periodic system steps at the first instant at or after each of its sample instants ``k / rate_hz``
(never twice for one instant), an event-driven system steps once after one of its sources produced a
new sample, systems of one instant step in the diagram's order, time never goes back. What differs
from :class:`~trocar.system.SimulatedClock`:

- **time is the wall clock.** ``t`` is ``time.perf_counter()`` minus the start of the run (the same
  clock as ``time.monotonic()`` on Linux); a step gets the time the tick actually started, its
  *nominal* instant plus its *lateness*. The due instants are the union of the periodic systems'
  sample instants, not a base tick.
- **sleep, then spin.** Until ``spin_s`` (default 0.3 ms) before the next instant the executor
  waits in ``select`` on the registered file descriptors; for the last ``spin_s`` it polls them with
  a zero timeout against ``time.perf_counter``. ``select``, not epoll: epoll rounds its timeout up to
  whole milliseconds.
- **boundary inputs arrive when they arrive.** A reader registered with :meth:`add_reader` (one fd)
  or :meth:`add_poller` (a changing set of fds, e.g. an OpenIGTLink endpoint's sockets) is called
  with the executor's time as soon as its fd is readable, during the sleep or the spin; it reads and
  calls :meth:`inject` (each sample handled on its own: the event-driven systems it made pending step
  at once) or ``diagram.inject(name, t, record)`` (the latest sample of the callback wins). The
  event-driven systems still pending after the callback are stepped then, in the diagram's order, at
  that time (Beasley & Howe's outer loop runs on each tracker sample, not at the next tick).
- **overruns are skipped, never burst.** A tick that starts after the next instant of one of its
  periodic systems steps that system once, and its schedule moves to the first instant after now:
  the missed instants are counted (``overruns`` ticks, ``skipped_instants`` in all) and never made up.
  This is the one policy, not an option: a periodic boundary block reads the present (a servo's state
  over its bus), so a made-up step would read the present again, stamped after the stall, not the
  instant it stands for, and a burst of them would load the bus and make the next instants late
  (``docs/homing.md``, "Missed ticks", for the MX-106 homing loop).
- **real-time options where the OS permits.** ``sched_fifo_priority`` (``SCHED_FIFO``), ``cpu``
  (affinity), ``mlockall``, ``gc_freeze`` are applied at the start of :meth:`run` and reverted at its
  end, or applied earlier by :meth:`apply_realtime` (before a robot is enabled: ``mlockall`` stalls the
  process for 100-200 ms) and reverted by :meth:`release_realtime`; each one refused is reported in
  :meth:`stats` under ``rt_options``, never raised (:mod:`trocar.system._rt_options`).
- **stop.** :meth:`stop` (a flag), ``until(t, diagram)`` after each tick, the duration, or SIGINT /
  SIGTERM (handlers installed for the run when called from the main thread, the previous ones put
  back after): :meth:`run` returns and :attr:`stop_reason` says why, so the caller's ``finally``
  disables the hardware.

Per tick the executor keeps its nominal instant, its lateness and its compute time (the time from
the tick's start to the end of its last step); :meth:`stats` summarises them for the run's manifest
(``timing``) with the host's steal time from ``/proc/stat`` over the run, so a stall of the whole
virtual machine can be told from a slow tick.

This module is the one part of ``trocar.system`` that reads the clock and waits on file descriptors:
it is the executor, the place the contract leaves time to.
"""

from __future__ import annotations

import math
import os
import select
import signal
import threading
import time
from collections.abc import Callable, Iterable

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_positive
from trocar.system._diagram import Diagram
from trocar.system._executor import PeriodicSchedule
from trocar.system._rt_options import apply_realtime_options, undo_realtime_options

#: The keys of :meth:`RealTimeExecutor.stats` (the manifest's ``timing``).
TIMING_KEYS = (
    "lateness_median_ms",
    "lateness_p99_ms",
    "lateness_p999_ms",
    "lateness_max_ms",
    "overruns",
    "late_2ms_fraction",
    "steal_ms",
    "steal_ms_per_cpu",
    "late_ticks",
    "rt_options",
    "ticks",
    "skipped_instants",
    "duration_s",
    "compute_median_ms",
    "compute_p99_ms",
    "compute_max_ms",
    "event_rounds",
)  # event_rounds: rounds that handled arriving input or a periodic poller call

_LATE_S = 2e-3
_MAX_LATE_LOGGED = 200


def read_steal_ticks(path: str = "/proc/stat") -> dict[str, int] | None:
    """Steal time per CPU (``cpu0``, ``cpu1``, ...) in clock ticks (``USER_HZ``), or None when unreadable.

    ``/proc/stat``'s ``cpuN`` lines list user, nice, system, idle, iowait, irq, softirq, steal, ...
    (proc(5)); steal is the time the hypervisor ran something else while this virtual CPU wanted to run.
    """
    try:
        with open(path) as f:
            lines = f.read().splitlines()
    except OSError:
        return None
    out = {}
    for line in lines:
        if line.startswith("cpu") and line[3:4].isdigit():
            parts = line.split()
            if len(parts) > 8:
                out[parts[0]] = int(parts[8])
    return out or None


class RealTimeExecutor:
    """Run a diagram on the wall clock (see the module docstring for the rules).

    Parameters
    ----------
    diagram : Diagram
    spin_s : float
        Busy-wait this long before each instant (default 0.3 ms, the spin of the measurements in
        ``docs/live.md``: it absorbs the wake-up delay of the sleep).
    sched_fifo_priority : int, optional
        Run under ``SCHED_FIFO`` at this priority (1-99) during :meth:`run`; default: not requested.
    cpu : int, optional
        Pin the calling thread to this CPU during :meth:`run`.
    mlockall : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` during :meth:`run` (no page faults in the loop).
    gc_freeze : bool
        ``gc.freeze()`` at the start of :meth:`run`: the objects alive then are never scanned again.
    handle_signals : bool
        Stop cleanly on SIGINT / SIGTERM (only when :meth:`run` is called from the main thread).
    max_wait_s : float
        Longest single wait (the stop flag is checked at least this often; default 50 ms).
    steal_sample_s : float
        Period of the ``/proc/stat`` steal samples taken in the slack after a tick (default 0.1 s).
    """

    def __init__(
        self,
        diagram: Diagram,
        *,
        spin_s: float = 3e-4,
        sched_fifo_priority: int | None = None,
        cpu: int | None = None,
        mlockall: bool = False,
        gc_freeze: bool = False,
        handle_signals: bool = True,
        max_wait_s: float = 0.05,
        steal_sample_s: float = 0.1,
    ):
        if not isinstance(diagram, Diagram):
            raise ValidationError(f"Expected diagram a trocar.system.Diagram, got {type(diagram).__name__}")
        self.diagram = diagram
        self.spin_s = check_positive(spin_s, "spin_s", allow_zero=True)
        if sched_fifo_priority is not None and not (
            isinstance(sched_fifo_priority, int) and 1 <= sched_fifo_priority <= 99
        ):
            raise ValidationError(
                f"Expected sched_fifo_priority an integer in [1, 99] or None, got {sched_fifo_priority!r}"
            )
        ncpu = os.cpu_count() or 1
        if cpu is not None and not (isinstance(cpu, int) and 0 <= cpu < ncpu):
            raise ValidationError(f"Expected cpu an integer in [0, {ncpu - 1}] or None, got {cpu!r}")
        self.sched_fifo_priority, self.cpu = sched_fifo_priority, cpu
        self.mlockall, self.gc_freeze, self.handle_signals = bool(mlockall), bool(gc_freeze), bool(handle_signals)
        self.max_wait_s = check_positive(max_wait_s, "max_wait_s")
        self.steal_sample_s = check_positive(steal_sample_s, "steal_sample_s")
        rates = {n: diagram.rate_hz(n) for n in diagram.names}
        self._periodic = [n for n, r in rates.items() if r is not None]
        self.rate_hz = max((rates[n] for n in self._periodic), default=None)
        eps = 1e-9 / self.rate_hz if self.rate_hz else 1e-12
        self._schedules = {n: PeriodicSchedule(rates[n], eps) for n in self._periodic}
        self._readers: dict[int, Callable[[float], None]] = {}
        self._pollers: list[list] = []  # [filenos, on_ready, every_s, next_due_s]
        self._stop = False
        self.stop_reason: str | None = None
        self.rt_options: dict = {}
        self._rt_undo: list[Callable[[], None]] | None = None  # set while the options are applied
        self.reset_clock()

    # ------------------------------------------------------------------ inputs
    def add_reader(self, fd, callback: Callable[[float], None]) -> None:
        """Call ``callback(t_s)`` whenever ``fd`` (an int or an object with ``fileno()``) is readable.

        The callback reads what arrived (without blocking) and injects it with ``diagram.inject``; the
        event-driven systems it made pending step right after it, at the same ``t_s``.
        """
        fileno = fd if isinstance(fd, int) else fd.fileno()
        if not callable(callback):
            raise ValidationError(f"Expected callback a callable(t_s), got {callback!r}")
        self._readers[int(fileno)] = callback

    def inject(self, name: str, t: float, record) -> None:
        """Deliver one boundary sample and step, at once and at ``t``, the event-driven systems it made
        pending (in the diagram's order), so that each sample is handled on its own.

        ``diagram.inject`` alone holds the sample for the end of the callback: two samples injected into
        one source in one callback then reach its event-driven readers as one (the latest; sample and
        hold). Use this method when every sample counts (a tracker stream read in bursts).
        """
        d = self.diagram
        d.inject(name, t, record)
        for n in d.names:
            if d.is_pending(n) and n not in self._schedules:
                d.step(n, t)

    def remove_reader(self, fd) -> None:
        self._readers.pop(fd if isinstance(fd, int) else fd.fileno(), None)

    def add_poller(
        self, filenos: Callable[[], Iterable[int]], on_ready: Callable[[float], None], *, every_s: float | None = None
    ) -> None:
        """A reader over a changing set of fds: ``filenos()`` is asked before each wait; when any of
        them is readable, ``on_ready(t_s)`` is called once (e.g. it pumps an OpenIGTLink endpoint,
        whose clients come and go, and injects what it received).

        ``every_s``: also call ``on_ready`` when that long has passed since its last call, readable or
        not (an endpoint's housekeeping: a client's reconnection attempts, the dead-peer check).
        """
        if not callable(filenos) or not callable(on_ready):
            raise ValidationError("Expected add_poller(filenos: callable() -> fds, on_ready: callable(t_s))")
        if every_s is not None:
            every_s = check_positive(every_s, "every_s")
        self._pollers.append([filenos, on_ready, every_s, 0.0])

    # ------------------------------------------------------------------ clock
    def reset_clock(self) -> None:
        """Forget the tick log and put the clock back to 0 (the diagram is not reset)."""
        for s in self._schedules.values():
            s.reset()
        for p in getattr(self, "_pollers", ()):
            p[3] = 0.0
        self.t = 0.0
        self._t_offset = 0.0
        self._nominal: list[float] = []
        self._late: list[float] = []
        self._compute: list[float] = []
        self._skipped = 0
        self._overruns = 0
        self._event_rounds = 0
        self._steal: list[tuple[float, dict[str, int]]] = []
        self._run_s = 0.0
        self.t0_perf: float | None = None
        self._t0_mono = time.monotonic() - self.t
        self.t0_epoch_s = time.time() - self.t

    def reset(self) -> None:
        """Reset the diagram and the clock."""
        self.diagram.reset()
        self.reset_clock()

    def now(self) -> float:
        """The executor's time now (s since the start of the run; only meaningful during :meth:`run`)."""
        return time.perf_counter() - self.t0_perf if self.t0_perf is not None else self.t

    def to_epoch(self, t_s: float) -> float:
        """An executor time as seconds since 1970 (``time.time()``'s clock at the run's start), for message
        timestamps. The real-time options are applied before the clock starts, so a slow ``mlockall``
        does not shift it."""
        return self.t0_epoch_s + t_s

    def to_time(self, monotonic_ns: int) -> float:
        """A ``time.monotonic_ns()`` reading (a socket's receive time) on the executor's clock."""
        return monotonic_ns * 1e-9 - self._t0_mono

    def stop(self, reason: str = "stop") -> None:
        """Ask :meth:`run` to return after the current tick (thread- and signal-safe)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self._stop = True

    @property
    def tick_log(self) -> dict[str, np.ndarray]:
        """Per tick: ``nominal_s`` (the instant served), ``lateness_s``, ``compute_s``."""
        return {
            "nominal_s": np.array(self._nominal),
            "lateness_s": np.array(self._late),
            "compute_s": np.array(self._compute),
        }

    # ------------------------------------------------------------------ real-time options
    def apply_realtime(self) -> dict:
        """Apply the real-time options now (idempotent), before :meth:`run`, e.g. before a robot is enabled:
        ``mlockall`` stalls the process for 100-200 ms, which must not fall inside a peer's watchdog. :meth:`run`
        then leaves them as they are, and :meth:`release_realtime` puts them back. Returns :attr:`rt_options`."""
        if self._rt_undo is None:
            self.rt_options, self._rt_undo = apply_realtime_options(
                self.sched_fifo_priority, self.cpu, self.mlockall, self.gc_freeze
            )
        return self.rt_options

    def release_realtime(self) -> None:
        """Put back the options :meth:`apply_realtime` applied (idempotent; the report in :meth:`stats` stays)."""
        if self._rt_undo is not None:
            undo_realtime_options(self._rt_undo)
            self._rt_undo = None

    def _install_signals(self) -> list[tuple[int, object]]:
        if not self.handle_signals or threading.current_thread() is not threading.main_thread():
            return []
        old = []

        def handler(signum, frame):
            self.stop(signal.Signals(signum).name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            old.append((sig, signal.signal(sig, handler)))
        return old

    # ------------------------------------------------------------------ loop
    def _fds(self) -> tuple[list[int], list[tuple[set, list]]]:
        fds = list(self._readers)
        groups = []
        for p in self._pollers:
            g = {int(f) for f in p[0]()}
            groups.append((g, p))
            fds.extend(g)
        return fds, groups

    def _wait(self, timeout_s: float) -> bool:
        """One ``select`` round on every registered fd (up to ``timeout_s``, shortened to the next
        periodic poller call); handle what is readable or due. Returns True when something was handled."""
        fds, groups = self._fds()
        now = self.now()
        due = [p for _, p in groups if p[2] is not None]
        if due:
            timeout_s = min(timeout_s, max(0.0, min(p[3] for p in due) - now))
        ready: list[int] = []
        if not fds:
            if timeout_s > 0:
                time.sleep(timeout_s)
        else:
            try:
                ready, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
            except (OSError, ValueError):  # a reader's fd was closed: drop it, never spin on the error
                for f in list(self._readers):
                    try:
                        select.select([f], [], [], 0.0)
                    except (OSError, ValueError):
                        del self._readers[f]
                if timeout_s > 0:
                    time.sleep(timeout_s)
                ready = []
        t = max(self.now(), self.t)
        rs = set(ready)
        handled = False
        for f in ready:
            cb = self._readers.get(f)
            if cb is not None:
                cb(t)
                handled = True
        for g, p in groups:
            if (g & rs) or (p[2] is not None and t >= p[3]):
                p[1](t)
                if p[2] is not None:
                    p[3] = t + p[2]
                handled = True
        if not handled:
            return False
        d = self.diagram
        for name in d.names:
            if d.is_pending(name) and name not in self._schedules:
                d.step(name, t)
        self.t = t
        self._event_rounds += 1
        return True

    def _sample_steal(self, t: float) -> None:
        s = read_steal_ticks()
        if s is not None:
            self._steal.append((t, s))

    def run(self, duration_s: float = math.inf, *, until: Callable[[float, Diagram], bool] | None = None) -> float:
        """Run for ``duration_s`` seconds of wall clock (``inf``: until :meth:`stop`, a signal or
        ``until(t, diagram)`` is true after a tick or an event round); return the time of the last tick or
        event round.

        A second call continues the clock where the first one stopped (the wall time in between is not
        counted); :meth:`reset_clock` starts again from 0. The steps: the real-time options and the signal
        handlers applied, the clock started (:meth:`_start_clock`), the ticks and the events between them
        (:meth:`_loop`, :meth:`_events_until`), then everything put back (:meth:`_end_run`).
        """
        try:
            duration = float(duration_s)
        except (TypeError, ValueError):
            duration = -1.0
        if not (duration >= 0.0):
            raise ValidationError(f"Expected duration_s >= 0 (s, inf for no limit), got {duration_s!r}")
        self._stop = False
        self.stop_reason = None
        start = self.t if self._nominal or self._event_rounds else 0.0
        own_rt = self._rt_undo is None  # applied here (and put back at the end) unless apply_realtime() came first
        self.apply_realtime()
        old_signals = self._install_signals()
        self._start_clock(start)
        wall0 = time.perf_counter()
        self._sample_steal(start)
        try:
            self._loop(start + duration, start + self.steal_sample_s, until)
        finally:
            self._end_run(wall0, old_signals, own_rt)
        return self.t

    def _start_clock(self, start: float) -> None:
        """Put the executor's time ``start`` at now on the three clocks (perf_counter, monotonic, epoch)."""
        self.t0_perf = time.perf_counter() - start
        self._t0_mono = time.monotonic() - start
        self.t0_epoch_s = time.time() - start  # t = 0 in seconds since 1970 (for timestamps others read)

    def _loop(self, end: float, next_steal: float, until: Callable[[float, Diagram], bool] | None) -> None:
        """Tick at each due instant before ``end``, then wait for events until ``end``; return on :meth:`stop`,
        a signal or ``until``.

        Per instant: sleep (in ``select``), then spin for the last ``spin_s``, handling inputs as they arrive
        (:meth:`_wait`); then the tick: each due periodic system and each pending event-driven one steps, in
        the diagram's order, and the tick's lateness, compute time and the instants passed over (an overrun,
        never made up) are logged. A steal sample is taken in the slack after a tick once ``steal_sample_s``
        has passed since the last one. The sleep, the spin and the tick stay in this one loop: as methods of
        their own they measured later ticks (median lateness +0.4 to +0.8 us under SCHED_FIFO, 500 Hz,
        ``benchmarks/bench_realtime.py``), a cost paid at every tick.
        """
        d = self.diagram
        scheds = self._schedules
        perf = time.perf_counter
        spin = self.spin_s
        while not self._stop:
            nominal = min((s.next_sample / s.rate_hz for s in scheds.values()), default=math.inf)
            if nominal >= end - 1e-12:  # no more instants in this run: wait for events until the end
                self._events_until(end, until)
                break
            while not self._stop:
                left = nominal - (perf() - self.t0_perf)
                if left <= 0.0:
                    break
                if (
                    self._wait(min(left - spin, self.max_wait_s) if left > spin else 0.0)
                    and until is not None
                    and until(self.t, d)
                ):
                    self.stop("until")
            if self._stop:
                break
            t = perf() - self.t0_perf
            self.t = t
            skipped = 0
            for name in d.names:
                sched = scheds.get(name)
                if sched is not None:
                    if sched.due(t):
                        first = sched.next_sample
                        d.step(name, t)
                        sched.advance(t)
                        last = (
                            sched.next_sample
                            if end == math.inf
                            else min(sched.next_sample, math.ceil(end * sched.rate_hz - 1e-6))
                        )
                        skipped += max(0, last - first - 1)  # instants of this run passed over
                elif d.is_pending(name):
                    d.step(name, t)
            c = perf() - self.t0_perf - t
            self._nominal.append(nominal)
            self._late.append(t - nominal)
            self._compute.append(c)
            if skipped > 0:
                self._overruns += 1
                self._skipped += skipped
            if until is not None and until(t, d):
                self.stop("until")
                break
            if t >= next_steal:
                nxt = min((s.next_sample / s.rate_hz for s in scheds.values()), default=math.inf)
                if nxt - (perf() - self.t0_perf) > 1e-3:  # in the slack only
                    self._sample_steal(t)
                    next_steal = t + self.steal_sample_s

    def _events_until(self, end: float, until: Callable[[float, Diagram], bool] | None) -> None:
        """After the run's last instant: handle arriving inputs until ``end`` (stop reason ``"duration"`` unless
        the run was stopped otherwise)."""
        d = self.diagram
        while not self._stop:
            left = end - self.now()
            if left <= 0:
                break
            if self._wait(min(left, self.max_wait_s)) and until is not None and until(self.t, d):
                self.stop("until")
        if self.stop_reason is None:
            self.stop_reason = "duration"

    def _end_run(self, wall0: float, old_signals: list[tuple[int, object]], own_rt: bool) -> None:
        """The last steal sample, the run's wall time, the clock stopped; the signal handlers put back, and the
        real-time options when this run applied them (an option that cannot be undone is left as it is)."""
        self._sample_steal(self.now())
        self._run_s += time.perf_counter() - wall0
        self.t0_perf = None
        for sig, h in old_signals:
            signal.signal(sig, h)
        if own_rt:
            self.release_realtime()

    # ------------------------------------------------------------------ statistics
    def stats(self) -> dict:
        """The run's timing for the manifest (``timing``): keys :data:`TIMING_KEYS`, times in ms.

        ``lateness_*``: of the ticks (tick start minus its nominal instant); ``overruns``: ticks at
        which a periodic system had missed at least one instant (``skipped_instants`` in all, never
        made up); ``late_2ms_fraction``: ticks later than 2 ms; ``steal_ms``: the host's steal time
        summed over the CPUs during the run (``steal_ms_per_cpu`` each); ``late_ticks``: the first 200
        ticks later than 2 ms with the steal measured over the ``/proc/stat`` sampling window around
        each (``steal_ms``, ``window_s``); ``rt_options``: what was requested and what took effect.
        """
        late = np.array(self._late) * 1e3
        comp = np.array(self._compute) * 1e3

        def q(a, p):
            return float(np.percentile(a, p)) if a.size else None

        steal_total, per_cpu = None, None
        hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        if len(self._steal) >= 2:
            a, b = self._steal[0][1], self._steal[-1][1]
            per_cpu = {k: 1e3 * (b[k] - a[k]) / hz for k in b if k in a}
            steal_total = float(sum(per_cpu.values()))
        late_ticks = []
        ts = [t for t, _ in self._steal]
        for nom, lt in zip(self._nominal, self._late):
            if lt > _LATE_S and len(late_ticks) < _MAX_LATE_LOGGED:
                entry = {
                    "t_s": round(nom + lt, 6),
                    "lateness_ms": round(lt * 1e3, 3),
                    "steal_ms": None,
                    "window_s": None,
                }
                i = int(np.searchsorted(ts, nom + lt))
                if 0 < i < len(ts):
                    a, b = self._steal[i - 1][1], self._steal[i][1]
                    entry["steal_ms"] = round(1e3 * sum(b[k] - a[k] for k in b if k in a) / hz, 3)
                    entry["window_s"] = round(ts[i] - ts[i - 1], 4)
                late_ticks.append(entry)
        n = late.size
        return {
            "lateness_median_ms": q(late, 50),
            "lateness_p99_ms": q(late, 99),
            "lateness_p999_ms": q(late, 99.9),
            "lateness_max_ms": float(late.max()) if n else None,
            "overruns": int(self._overruns),
            "late_2ms_fraction": float(np.mean(late > _LATE_S * 1e3)) if n else 0.0,
            "steal_ms": steal_total,
            "steal_ms_per_cpu": per_cpu,
            "late_ticks": late_ticks,
            "rt_options": self.rt_options,
            "ticks": int(n),
            "skipped_instants": int(self._skipped),
            "duration_s": float(self._run_s),
            "compute_median_ms": q(comp, 50),
            "compute_p99_ms": q(comp, 99),
            "compute_max_ms": float(comp.max()) if n else None,
            "event_rounds": int(self._event_rounds),
        }
