"""The speed reference of ``benchmarks/bench_system.py``: the legacy multi-rate loop (``trocar.sim.MultiRateLoop``
before every loop became a :mod:`trocar.system` diagram), hand-wired loops without the component contract.
Not part of the package and not a test oracle (the tests compare with recorded traces,
``tests/data/reference_traces/``): loaded by file path (``importlib.util.spec_from_file_location``);
``tests/sim/test_loop.py`` checks that it schedules as the benchmark assumes.

It uses the same sampling rule as the simulated clock (:class:`trocar.system.PeriodicSchedule`).

A component is any object with ``step(t, inputs) -> outputs``. The loop ticks at a base
rate; a component with rate ``r`` steps on the first base tick at or after each of its
sample instants ``k / r`` (sample and hold: between its steps, its last outputs stay on the
bus). Components step in the order they were added, so a sensor added before a controller is
read by that controller in the same tick. Each component's inputs are built from the bus by
a function of ``(t, bus)``; its outputs are stored on the bus under its name.

Example
-------
>>> loop = MultiRateLoop(base_rate_hz=1000.0)
>>> loop.add("controller", ctrl, 100.0, lambda t, bus: CtrlInputs(bus["plant"].y))
>>> loop.add("plant", plant, 1000.0, lambda t, bus: PlantInputs(bus["controller"].u), initial=plant.outputs())
>>> loop.run(2.0)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from trocar.errors import ValidationError
from trocar.geometry import check_positive
from trocar.system import PeriodicSchedule

__all__ = ["Component", "MultiRateLoop", "Recorder"]


class Component(Protocol):
    """Anything the loop can clock."""

    def step(self, t: float, inputs: Any) -> Any: ...


@dataclass
class _Entry:
    name: str
    component: Component
    rate_hz: float
    make_inputs: Callable[[float, dict], Any]
    schedule: PeriodicSchedule
    steps: int = 0


class Recorder:
    """A sink for :class:`MultiRateLoop`: stores the dict its input function returns, with the time.

    Diagrams use the typed :class:`trocar.system.Recorder` instead.

    ``columns()`` returns ``{"t_s": [...], key: [...], ...}`` as lists.
    """

    def __init__(self):
        self._t: list[float] = []
        self._rows: list[dict] = []

    def step(self, t: float, inputs: dict) -> None:
        self._t.append(t)
        self._rows.append(dict(inputs))

    def columns(self) -> dict[str, list]:
        out: dict[str, list] = {"t_s": list(self._t)}
        for key in self._rows[0] if self._rows else {}:
            out[key] = [row[key] for row in self._rows]
        return out

    def __len__(self) -> int:
        return len(self._t)


@dataclass
class MultiRateLoop:
    """Clock components at their own rates on a common base tick.

    Parameters
    ----------
    base_rate_hz : float
        Rate of the base tick; no component may be faster.
    """

    base_rate_hz: float
    _entries: list[_Entry] = field(default_factory=list, init=False)
    bus: dict[str, Any] = field(default_factory=dict, init=False)
    t: float = field(default=0.0, init=False)
    _tick: int = field(default=0, init=False)

    def __post_init__(self):
        self.base_rate_hz = check_positive(self.base_rate_hz, "base_rate_hz")

    def add(
        self,
        name: str,
        component: Component,
        rate_hz: float,
        make_inputs: Callable[[float, dict], Any],
        *,
        initial: Any = None,
    ) -> None:
        """Add a component stepped at ``rate_hz``; ``initial`` is its output before its first step."""
        rate = check_positive(rate_hz, "rate_hz")
        if rate > self.base_rate_hz * (1 + 1e-12):
            raise ValidationError(
                f"Expected rate_hz <= base_rate_hz = {self.base_rate_hz:g} for component {name!r}, got {rate_hz!r}"
            )
        if any(e.name == name for e in self._entries):
            raise ValidationError(f"Expected a new component name, got {name!r} twice")
        if not callable(getattr(component, "step", None)):
            raise ValidationError(
                f"Expected component {name!r} to have a step(t, inputs) method, got {type(component).__name__}"
            )
        self._entries.append(
            _Entry(name, component, rate, make_inputs, PeriodicSchedule(rate, 1e-9 / self.base_rate_hz))
        )
        self.bus[name] = initial

    def steps_of(self, name: str) -> int:
        """How many times the named component has stepped."""
        for e in self._entries:
            if e.name == name:
                return e.steps
        raise ValidationError(f"Expected the name of an added component, got {name!r}")

    def tick(self) -> None:
        """Advance one base tick: step every component whose sample instant has come."""
        t = self._tick / self.base_rate_hz
        self.t = t
        for e in self._entries:
            if e.schedule.due(t):
                self.bus[e.name] = e.component.step(t, e.make_inputs(t, self.bus))
                e.steps += 1
                e.schedule.advance(t)  # next sample instant strictly after t (skips none: rate <= base rate)
        self._tick += 1

    def run(self, duration_s: float, *, until: Callable[[float, dict], bool] | None = None) -> float:
        """Tick for ``duration_s`` seconds (or until ``until(t, bus)`` is true); return the time reached."""
        duration = check_positive(duration_s, "duration_s", allow_zero=True)
        n = int(round(duration * self.base_rate_hz))
        for _ in range(n):
            self.tick()
            if until is not None and until(self.t, self.bus):
                break
        return self.t
