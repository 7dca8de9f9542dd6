"""What the checks run on: a component, how to build a fresh one, and the inputs to step it with."""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar._contract._leaf import LeafSystem, check_declarations
from trocar.errors import ValidationError
from trocar.system._diagram import DiagramBuilder

#: Steps of a run when ``inputs`` is a callable (or ``None``, for a source).
DEFAULT_STEPS = 25

#: The step period of an event-driven system in the checks (s): 100 Hz.
EVENT_PERIOD_S = 0.01


class ContractViolation(AssertionError):
    """A component broke its contract: names the system, the check and (where one) the field.

    Attributes
    ----------
    system : str
        The component's name (its class name, or the case's name).
    check : str
        The check that failed (one of :data:`trocar.system.testing.CHECKS`).
    field : str or None
        The input or output field concerned (``frame.t_capture_s``), if one.
    """

    def __init__(self, system: str, check: str, message: str, field: str | None = None):
        self.system, self.check, self.field = system, check, field
        where = f", field {field}" if field else ""
        super().__init__(f"{system} fails check {check!r}{where}: {message}")


@dataclass(frozen=True)
class Case:
    """A component to check: how to build it and what to step it with.

    Parameters
    ----------
    make : callable ``(numpy.random.Generator) -> LeafSystem``
        Builds a fresh instance from a seeded generator (the same seed, the same instance).
    inputs : sequence of records, callable ``(times_s) -> sequence of records``, or None
        One input record per step (``None`` for a periodic source; for an event-driven source,
        the samples injected); a callable receives the step times (s) and returns one record per
        time.
    name : str, optional
        Shown in messages and test ids (default: the class name of ``make``'s instance).
    """

    make: Callable[[np.random.Generator], LeafSystem]
    inputs: Sequence[Any] | Callable[[Sequence[float]], Sequence[Any]] | None = None
    name: str | None = None

    def __repr__(self) -> str:  # the pytest id
        return self.name or getattr(self.make, "__name__", "case")


def _read_only_arrays(obj, memo: dict, seen: set, depth: int = 0) -> None:
    """Put every read-only array reachable from ``obj`` into ``memo`` as itself."""
    if depth > 50 or id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        if not obj.flags.writeable:
            memo[id(obj)] = obj
        return
    if isinstance(obj, (str, bytes, int, float, bool, type(None), type)):
        return
    if isinstance(obj, dict):
        children = list(obj.values())
    elif isinstance(obj, (list, tuple, set, frozenset)):
        children = list(obj)
    else:
        children = list(getattr(obj, "__dict__", {}).values())
    for child in children:
        _read_only_arrays(child, memo, seen, depth + 1)


def clone(obj):
    """``copy.deepcopy`` that shares read-only arrays instead of copying them (they cannot change,
    and a deep copy of one would be writeable: a held output would no longer be frozen)."""
    memo: dict = {}
    _read_only_arrays(obj, memo, set())
    return copy.deepcopy(obj, memo)


def _times(system: LeafSystem, n: int) -> list[float]:
    rate = getattr(system, "rate_hz", None)
    period = EVENT_PERIOD_S if rate is None else 1.0 / float(rate)
    return [k * period for k in range(n)]


class Subject:
    """A component under check: the instance given, fresh instances, its inputs and step times."""

    def __init__(self, system, inputs=None, *, make=None, name: str | None = None, seed: int = 0):
        if isinstance(system, Case):
            make = system.make if make is None else make
            inputs = system.inputs if inputs is None else inputs
            name = name or system.name
            system = None
        if system is None:
            if make is None:
                raise ValidationError("Expected a LeafSystem instance, a Case, or make=, got none of them")
            system = make(np.random.default_rng(seed))
            self._pristine = None
        else:
            try:
                self._pristine = clone(system)  # before anything steps it
            except Exception as e:
                if make is None:
                    raise ValidationError(
                        f"Expected make= (a factory make(rng)) for a {type(system).__name__} that copy.deepcopy "
                        f"cannot copy ({type(e).__name__}: {e})"
                    ) from None
                self._pristine = None
        self.system = system
        self._make = make
        self.seed = seed
        self.name = name or type(system).__name__
        self.on_nan = getattr(system, "on_nan", "propagate")  # the instance's, if it set its own
        self.on_stale = getattr(system, "on_stale", None)
        check_declarations(self.on_nan, self.on_stale, self.name)
        # an event-driven source is never stepped by an executor: its samples arrive by Diagram.inject
        self.by_injection = system.input_type() is None and getattr(system, "rate_hz", None) is None
        self.inputs, self.times = self._resolve_inputs(inputs)

    def _resolve_inputs(self, inputs):
        has_inputs = self.system.input_type() is not None or self.by_injection
        if inputs is None:
            if has_inputs:
                raise ValidationError(
                    f"Expected inputs (a sequence of {self._input_name()} records, or a callable of the step "
                    f"times) for {self.name}, which has inputs, got None"
                )
            times = _times(self.system, DEFAULT_STEPS)
            return [None] * len(times), times
        if callable(inputs):
            times = _times(self.system, DEFAULT_STEPS)
            seq = list(inputs(times))
        else:
            seq = list(inputs)
            times = _times(self.system, len(seq))
        if len(seq) != len(times) or len(seq) < 4:
            raise ValidationError(
                f"Expected at least 4 input records for {self.name}, one per step time, got {len(seq)}"
            )
        tp = self.system.input_type() if not self.by_injection else self.system.output_type()
        for k, rec in enumerate(seq):
            if tp is None and rec is not None or tp is not None and not isinstance(rec, tp):
                raise ValidationError(
                    f"Expected inputs[{k}] for {self.name} a {self._input_name()}, got {type(rec).__name__}"
                )
        return seq, times

    def _input_name(self) -> str:
        tp = self.system.output_type() if self.by_injection else self.system.input_type()
        return getattr(tp, "__name__", repr(tp))

    def fresh(self) -> LeafSystem:
        """A new instance, as the given one was before it stepped (same seed, same state)."""
        if self._make is not None:
            return self._make(np.random.default_rng(self.seed))
        return clone(self._pristine)

    def stepper(self, system: LeafSystem) -> Callable[[float, Any], Any]:
        """``f(t, inputs) -> outputs``: the step, or for an event-driven source (never stepped: an
        :class:`ExternalSource`, a tracker's frames) the sample injected into a diagram holding it
        and read back."""
        if not self.by_injection:
            return system.step
        b = DiagramBuilder()
        b.add("source", system)
        d = b.build()

        def inject(t, sample):
            d.inject("source", t, sample)
            return d.output("source")

        return inject

    def fail(self, check: str, message: str, field: str | None = None) -> ContractViolation:
        return ContractViolation(self.name, check, message, field)

    def run(self, check: str, system: LeafSystem, steps, *, allow_raise: bool = False) -> list:
        """Outputs of ``system`` stepped over ``steps`` (``(t, record)`` pairs); a step that raises
        is a violation of ``check`` (unless ``allow_raise``)."""
        step = self.stepper(system)
        outs = []
        for k, (t, rec) in enumerate(steps):
            try:
                outs.append(step(t, rec))
            except Exception as e:
                if allow_raise:
                    raise
                raise self.fail(check, f"step {k} (t = {t:g} s) raised {type(e).__name__}: {e}") from e
        return outs

    def clean_steps(self) -> list[tuple[float, Any]]:
        return list(zip(self.times, self.inputs))


def first_difference(a, b, path: str = "") -> str | None:
    """The dotted path of the first field where records ``a`` and ``b`` differ (``""``: the
    records themselves, e.g. of two types), or ``None`` if they are equal."""
    from trocar._contract._records import records_equal

    if records_equal(a, b):
        return None
    if dataclasses.is_dataclass(a) and not isinstance(a, type) and type(a) is type(b):
        for f in dataclasses.fields(a):
            d = first_difference(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}" if path else f.name)
            if d is not None:
                return d
    return path
