"""The contract of a time-stepped component (a *leaf system*).

A leaf system is a block with one typed input record and one typed output record, stepped by
an executor (:class:`~trocar.system.SimulatedClock` now, a wall-clock executor later):

``Inputs`` : record type or ``None``
    Its input ports are the fields of this frozen dataclass (``None``: a source, no inputs).
``Outputs`` : record type
    Its output ports are the fields of this frozen dataclass.
``rate_hz`` : float or ``None``
    Periodic at this rate, or event-driven (``None``, :data:`EVENT`): stepped once after any
    of its connected sources produced a new sample (a sensor sample, a camera frame).
``initial_output()``
    The output before the first step (what a reader sees until then, sample-and-hold).
``reset()``
    Back to the state of a fresh instance built with the same arguments, including the
    position of its random generator (saved at construction, see :class:`GeneratorSnapshot`).
``step(t, inputs) -> outputs``
    Advance to time ``t`` (s, non-decreasing: the executor's guarantee) with ``inputs`` (an
    ``Inputs`` record, never mutated) and return a new ``Outputs`` record (frozen, read-only
    arrays). Logging, plotting and publishing happen only in sinks
    (:class:`~trocar.system.Recorder`), never inside a step.

Samples that can be stale carry their own time (``t_capture_s``, ``t_sample_s``) so that the
same staleness rule runs under the simulated and under the wall clock; each component
documents what it does with stale, NaN and out-of-order samples, and the conformance suite
(``tests/conformance/``) checks it.

This follows Drake's ``LeafSystem`` (declared ports, periodic updates, sinks) with one
difference: our systems keep their state in themselves rather than in a separate context,
which is why ``reset()`` is part of the contract.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from trocar.errors import ValidationError

__all__ = ["LeafSystem", "EVENT", "GeneratorSnapshot", "check_rate"]

#: ``rate_hz`` of an event-driven system.
EVENT = None


def check_rate(rate_hz, name: str = "rate_hz") -> float | None:
    """A positive finite rate in Hz, or ``None`` (event-driven)."""
    if rate_hz is None:
        return None
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        raise ValidationError(
            f"Expected {name} a positive number of Hz or None (event-driven), got {rate_hz!r}"
        ) from None
    if not (r > 0.0 and np.isfinite(r)):
        raise ValidationError(f"Expected {name} a positive number of Hz or None (event-driven), got {rate_hz!r}")
    return r


class GeneratorSnapshot:
    """The state of a ``numpy.random.Generator`` at one moment, to put it back there.

    A component saves one at the end of its constructor and restores it in ``reset()``, so
    that a reset component draws the same numbers as a fresh one.
    """

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.state = rng.bit_generator.state

    def restore(self) -> None:
        self.rng.bit_generator.state = self.state


class LeafSystem:
    """Base class of the components (see the module docstring for the contract).

    Subclasses set the class attributes ``Inputs`` and ``Outputs``, set ``self.rate_hz`` (or
    the class attribute), and implement ``initial_output``, ``reset`` and ``step``. Components
    that draw random numbers keep their generator in ``self.rng`` (the diagram snapshots every
    generator when it is built, so ``Diagram.reset()`` replays the first run).
    """

    Inputs: ClassVar[type | None] = None
    Outputs: ClassVar[type]
    rate_hz: float | None = EVENT

    def input_type(self) -> type | None:
        """The input record type of this instance (default: the class's ``Inputs``)."""
        return type(self).Inputs

    def output_type(self) -> type:
        """The output record type of this instance (default: the class's ``Outputs``)."""
        return type(self).Outputs

    def initial_output(self) -> Any:
        raise NotImplementedError(f"{type(self).__name__}.initial_output()")

    def reset(self) -> None:
        raise NotImplementedError(f"{type(self).__name__}.reset()")

    def step(self, t: float, inputs: Any) -> Any:
        raise NotImplementedError(f"{type(self).__name__}.step(t, inputs)")
