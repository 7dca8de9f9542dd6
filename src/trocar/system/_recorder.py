"""Sinks and sources: the recorder (logging outside the components) and time-only sources."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar._contract._leaf import EVENT, LeafSystem, check_rate
from trocar._contract._records import Record
from trocar.errors import ValidationError


@dataclass(frozen=True)
class NoOutputs(Record):
    """The output of a sink: nothing."""


#: The one ``NoOutputs`` value a sink returns at every step (a record without fields: nothing to copy or change).
_NOTHING = NoOutputs()


_INPUT_RECORDS: dict[tuple, type] = {}


def _input_record(name: str, ports: Mapping[str, Any]) -> type:
    """The input record of a recorder with these ports: one type per set of ports and types (two
    recorders of the same ports take the same records)."""
    if not ports:
        raise ValidationError(f"Expected at least one port for {name}, got none")
    for key in ports:
        if not isinstance(key, str) or not key.isidentifier() or key == "t_s":
            raise ValidationError(f"Expected port names that are identifiers other than 't_s', got {key!r}")
    key = (name, *ports.items())
    try:
        cached = _INPUT_RECORDS.get(key)
    except TypeError:  # an unhashable annotation: a type of its own
        return dataclasses.make_dataclass(name, [(k, tp) for k, tp in ports.items()], bases=(Record,), frozen=True)
    if cached is None:
        cached = dataclasses.make_dataclass(name, [(k, tp) for k, tp in ports.items()], bases=(Record,), frozen=True)
        _INPUT_RECORDS[key] = cached
    return cached


class Recorder(LeafSystem):
    """A sink: logs its inputs at each step with the time (Drake's ``VectorLogSink``).

    Parameters
    ----------
    ports : mapping of str to type
        Input port names and types, e.g. ``{"p_tip_world": np.ndarray, "switched": bool}``.
    rate_hz : float or None
        Logging rate, or ``None`` to log each time a connected source produces a sample.

    Notes
    -----
    ``columns()`` gives ``{"t_s": [...], port: [...], ...}`` as lists, ``arrays()`` the same as
    arrays. Values are logged as received (records' arrays are read-only, so nothing is copied).
    """

    Outputs = NoOutputs

    def __init__(self, ports: Mapping[str, Any], rate_hz: float | None = EVENT):
        self.ports = dict(ports)
        self._Inputs = _input_record("RecorderInputs", self.ports)
        self.rate_hz = check_rate(rate_hz)
        self.reset()

    def input_type(self) -> type:
        return self._Inputs

    def initial_output(self) -> NoOutputs:
        return _NOTHING

    def reset(self) -> None:
        self._t: list[float] = []
        self._rows: dict[str, list] = {k: [] for k in self.ports}
        self._appends = tuple((k, col.append) for k, col in self._rows.items())

    def step(self, t: float, inputs) -> NoOutputs:
        self._t.append(t)
        for k, append in self._appends:
            append(getattr(inputs, k))
        return _NOTHING

    def columns(self) -> dict[str, list]:
        return {"t_s": list(self._t), **{k: list(v) for k, v in self._rows.items()}}

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.columns().items()}

    def __len__(self) -> int:
        return len(self._t)


class ConstantSource(LeafSystem):
    """A source whose output is always ``value`` (a record); periodic or, by default, never stepped."""

    on_nan = "none"

    def __init__(self, value: Any, rate_hz: float | None = EVENT):
        if not dataclasses.is_dataclass(value) or isinstance(value, type):
            raise ValidationError(f"Expected a record (a dataclass instance) as value, got {type(value).__name__}")
        self.value = value
        self.rate_hz = check_rate(rate_hz)

    def output_type(self) -> type:
        return type(self.value)

    def initial_output(self):
        return self.value

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs) -> Any:
        return self.value


class FunctionSource(LeafSystem):
    """A periodic source whose output is a pure function of time: ``fn(t) -> Outputs``.

    For schedules (a sequence of targets, a reference trajectory). ``fn`` must depend on ``t``
    only (no state, no clock, no randomness); ``initial_output()`` is ``fn(0.0)``.
    """

    on_nan = "none"

    def __init__(self, fn: Callable[[float], Any], outputs: type, rate_hz: float):
        self.fn = fn
        self._Outputs = outputs
        self.rate_hz = check_rate(rate_hz)
        if self.rate_hz is None:
            raise ValidationError("Expected rate_hz a positive number of Hz for a FunctionSource, got None")

    def output_type(self) -> type:
        return self._Outputs

    def initial_output(self):
        return self.fn(0.0)

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs) -> Any:
        return self.fn(t)


class ExternalSource(LeafSystem):
    """A boundary input: an event-driven source whose samples come from outside the diagram.

    An executor delivers each arriving sample with ``Diagram.inject(name, t, record)``, which
    triggers the event-driven systems connected to it (the live bench's tracker and robot
    feedback arrive this way). It is never stepped; before the first sample its output is
    ``initial`` (a record whose time field says "no sample yet", e.g. ``t_sample_s = -inf``).
    """

    def __init__(self, initial: Any):
        if not dataclasses.is_dataclass(initial) or isinstance(initial, type):
            raise ValidationError(f"Expected a record (a dataclass instance) as initial, got {type(initial).__name__}")
        self.initial = initial
        self.rate_hz = EVENT

    def output_type(self) -> type:
        return type(self.initial)

    def initial_output(self):
        return self.initial

    def reset(self) -> None:
        pass

    def step(self, t: float, inputs) -> Any:
        raise ValidationError("Expected an ExternalSource to receive samples by Diagram.inject, not to be stepped")
