"""Executors: who decides when each system of a diagram steps.

An executor owns time; the :class:`~trocar.system.Diagram` owns the wiring and the held
outputs. Every executor obeys the same rules, so one diagram runs under any of them:

- a periodic system (``rate_hz = r``) steps at the first instant at or after each of its
  sample instants ``k / r``, never twice for one instant, never skipping one;
- an event-driven system (``rate_hz = None``) steps once after any of its connected sources
  produced a new output (or an external sample was injected into one), in the same instant
  when the source comes before it in the diagram's order, else at the next;
- within one instant, systems step in the diagram's order; time never goes back.

:class:`SimulatedClock` advances a base tick in simulated time (sample and hold between a
system's steps; the tick must be at least as fast as every periodic system). A wall-clock
executor (the live bench) implements the same :class:`Executor` interface: it sleeps until
the next due instant, injects samples arriving on sockets with :meth:`Diagram.inject`, and
steps the due and the pending systems in the same order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.system._diagram import Diagram


class Executor(Protocol):
    """What runs a diagram: ``run(duration_s)`` advances it and returns the time reached."""

    diagram: Diagram

    def run(self, duration_s: float, *, until: Callable[[float, Diagram], bool] | None = None) -> float: ...


class PeriodicSchedule:
    """Sample instants ``k / rate_hz`` of a periodic system, checked against tick times.

    ``due(t)`` is true at the first tick at or after the next sample instant (within ``eps``);
    ``advance(t)`` moves to the first sample instant strictly after ``t``, so a system slower
    than the tick never steps twice for one instant and one faster than it would skip.
    ``next_due_s`` is that instant, ``next_sample / rate_hz``, computed once per advance (an executor's
    inner loop compares ``t + eps_s >= next_due_s``, the same test as ``due``).
    """

    def __init__(self, rate_hz: float, eps_s: float):
        self.rate_hz = float(rate_hz)
        self.eps_s = float(eps_s)
        self.next_sample = 0
        self.next_due_s = 0.0

    def due(self, t: float) -> bool:
        return t + self.eps_s >= self.next_due_s

    def advance(self, t: float) -> None:
        self.next_sample = math.floor((t + self.eps_s) * self.rate_hz) + 1
        self.next_due_s = self.next_sample / self.rate_hz

    def reset(self) -> None:
        self.next_sample = 0
        self.next_due_s = 0.0


class SimulatedClock:
    """Run a diagram in simulated time on a base tick (multi-rate, sample and hold, deterministic).

    Parameters
    ----------
    diagram : Diagram
    base_rate_hz : float, optional
        The tick; default the fastest periodic system's rate. No periodic system may be faster.
    """

    def __init__(self, diagram: Diagram, base_rate_hz: float | None = None):
        self.diagram = diagram
        rates = {n: diagram.rate_hz(n) for n in diagram.names}
        periodic = [r for r in rates.values() if r is not None]
        if base_rate_hz is None:
            if not periodic:
                raise ValidationError("Expected base_rate_hz for a diagram without periodic systems, got None")
            base_rate_hz = max(periodic)
        self.base_rate_hz = check_positive(base_rate_hz, "base_rate_hz")
        for name, r in rates.items():
            if r is not None and r > self.base_rate_hz * (1 + 1e-12):
                raise ValidationError(
                    f"Expected rate_hz <= base_rate_hz = {self.base_rate_hz:g} for system {name!r}, got {r!r}"
                )
        eps = 1e-9 / self.base_rate_hz
        # The plan, in the diagram's order: runs of consecutive periodic systems of one rate share a schedule (their
        # sample instants are the same, so they are due at the same ticks and step one after the other, as one by
        # one), each event-driven system stands alone; each system's step has its wiring resolved once.
        self._schedules: dict[str, PeriodicSchedule] = {}
        plan: list[tuple[PeriodicSchedule | None, str, list]] = []
        for n in diagram.names:
            r = rates[n]
            if r is not None and plan and plan[-1][0] is not None and plan[-1][0].rate_hz == float(r):
                plan[-1][2].append(diagram.stepper(n))
                self._schedules[n] = plan[-1][0]
                continue
            sched = PeriodicSchedule(r, eps) if r is not None else None
            if sched is not None:
                self._schedules[n] = sched
            plan.append((sched, n, [diagram.stepper(n)]))
        self._plan = tuple((sched, n, tuple(steps)) for sched, n, steps in plan)
        self._tick = 0
        self.t = 0.0

    def reset(self) -> None:
        """Reset the diagram and the clock to time 0."""
        self.diagram.reset()
        for s in {id(s): s for s in self._schedules.values()}.values():
            s.reset()
        self._tick = 0
        self.t = 0.0

    def tick(self) -> None:
        """Advance one base tick: step every due periodic and every pending event-driven system."""
        t = self._tick / self.base_rate_hz
        self.t = t
        is_pending = self.diagram.is_pending
        for sched, name, steps in self._plan:
            if sched is not None:
                if t + sched.eps_s >= sched.next_due_s:
                    for step in steps:
                        step(t)
                    sched.advance(t)
            elif is_pending(name):
                steps[0](t)
        self._tick += 1

    def run(self, duration_s: float, *, until: Callable[[float, Diagram], bool] | None = None) -> float:
        """Tick for ``duration_s`` seconds (``round(duration_s * base_rate_hz)`` ticks) or until
        ``until(t, diagram)`` is true after a tick; return the time of the last tick."""
        duration = check_positive(duration_s, "duration_s", allow_zero=True)
        n = int(round(duration * self.base_rate_hz))
        for _ in range(n):
            self.tick()
            if until is not None and until(self.t, self.diagram):
                break
        return self.t
