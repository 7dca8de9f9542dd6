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
same staleness rule runs under the simulated and under the wall clock. Each component declares
on its class what it does with a NaN and with a stale input, and
:func:`trocar.system.testing.check_leaf_system` verifies exactly that declaration:

``on_nan`` : one of :data:`ON_NAN`, or a mapping (default ``"propagate"``)
    What a step does when a float input (an element of a float array, or a float scalar such
    as a sample time, in the record or in a record nested in it) is NaN:

    - ``"propagate"`` (the default): the step never raises, and the NaN reaches the outputs
      (some float output is non-finite, or the outputs differ from those of the clean input,
      at once or within the steps after, the NaN sample held); the consumer decides. A plant
      or a sensor model has no fallback. A sink (no float output) has nothing to reach.
    - ``"hold"``: the step never raises and its output is finite, with every float array equal
      to the last output's (the sample is ignored; stamps and flags may change).
    - ``"fallback"``: the step never raises and its output is finite (a safe value, such as a
      zero twist or the previous estimate).
    - ``"ignore"``: the field is not read: the output equals the clean input's.
    - ``"raise"``: the step raises a :class:`~trocar.errors.ValidationError` (a ``ValueError``)
      whose message names the field.
    - ``"fault"``: the step raises a :class:`~trocar.errors.TrocarError` (the component stops:
      a homing failure, a refused command; the message need not name the field).
    - ``"none"``: the inputs have no float field (a source, or integer and boolean inputs only).

    A mapping declares per field: ``{"*": "raise", "frame.t_capture_s": "hold"}``. A key is a
    dotted field path (``frame.t_capture_s``), a nested record's field (``surface``: all of its
    fields), or a bare field name matched at any depth; the longest matching key wins, ``"*"``
    is the rest (``"propagate"`` if absent). A component whose behaviour depends on a
    constructor argument may set ``self.on_nan`` in ``__init__`` (the checks read the
    instance's; validate it with :func:`check_declarations`).

``on_stale`` : one of :data:`ON_STALE` (default ``None``)
    What a step does with a sample whose own time (a float field named ``t_..._s``,
    ``time_s``, or an element of a ``..._times_s`` tuple) is old:

    - ``None``: not declared (the component has no sample times, or keeps no rule on them).
    - ``"hold"``: a sample not newer than the last one used (the same sample again, or an older
      one arriving out of order) leaves the output equal to the last output.
    - ``"fallback"``: a sample 10 s older than the step time gives, without raising, an output
      that differs from the one a fresh sample gives (the component noticed and fell back: held
      a setpoint, went conservative).
    - ``"fault"``: a sample 10 s older than the step time raises a
      :class:`~trocar.errors.TrocarError`.

The declarations are checked when the class is created (``__init_subclass__``): a value outside
the allowed ones is a :class:`~trocar.errors.ValidationError` naming the class.

This follows Drake's ``LeafSystem`` (declared ports, periodic updates, sinks) with one
difference: our systems keep their state in themselves rather than in a separate context,
which is why ``reset()`` is part of the contract.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from trocar.errors import ValidationError

#: ``rate_hz`` of an event-driven system.
EVENT = None

#: Allowed values of ``LeafSystem.on_nan`` (see the module docstring).
ON_NAN = ("propagate", "hold", "fallback", "ignore", "raise", "fault", "none")

#: Allowed values of ``LeafSystem.on_stale`` (see the module docstring).
ON_STALE = (None, "hold", "fallback", "fault")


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


def check_declarations(on_nan, on_stale, owner: str) -> None:
    """Raise ``ValidationError`` naming ``owner`` unless ``on_nan`` is one of :data:`ON_NAN` (or a
    mapping of field keys to those, ``"none"`` excepted) and ``on_stale`` one of :data:`ON_STALE`."""
    if isinstance(on_nan, dict):
        for key, value in on_nan.items():
            if not isinstance(key, str) or not key:
                raise ValidationError(f"Expected {owner}.on_nan keys to be field paths or '*', got {key!r}")
            if value not in ON_NAN or value == "none":
                allowed = ", ".join(repr(v) for v in ON_NAN if v != "none")
                raise ValidationError(f"Expected {owner}.on_nan[{key!r}] one of {allowed}, got {value!r}")
    elif on_nan not in ON_NAN:
        raise ValidationError(
            f"Expected {owner}.on_nan one of {', '.join(map(repr, ON_NAN))} or a mapping of fields to them, got "
            f"{on_nan!r}"
        )
    if on_stale not in ON_STALE:
        raise ValidationError(f"Expected {owner}.on_stale one of {', '.join(map(repr, ON_STALE))}, got {on_stale!r}")


def nan_behaviour(on_nan, path: str) -> str:
    """The declared behaviour for a NaN in the input field ``path`` (dotted, ``frame.t_capture_s``)."""
    if not isinstance(on_nan, dict):
        return on_nan
    parts = path.replace("[", ".[").split(".")
    best, best_len = on_nan.get("*", "propagate"), -1
    for key, value in on_nan.items():
        if key == "*":
            continue
        k = key.split(".")
        n = len(k)
        prefix = parts[:n] == k
        bare = n == 1 and k[0] in parts
        if (prefix or bare) and (n if prefix else 0) > best_len:
            best, best_len = value, n if prefix else 0
    return best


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

    ``on_nan`` and ``on_stale`` declare what the component does with a NaN and with a stale
    input (module docstring); they are inherited, and checked when a subclass is created.
    ``_abstract = True`` in a class's own body marks a base meant to be subclassed, not
    instantiated: :func:`trocar.system.testing.discover_leaf_systems` skips it (the attribute is
    not inherited by that rule: each concrete subclass is discovered).
    """

    Inputs: ClassVar[type | None] = None
    Outputs: ClassVar[type]
    rate_hz: float | None = EVENT
    on_nan: ClassVar[str | dict[str, str]] = "propagate"
    on_stale: ClassVar[str | None] = None
    _abstract: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        check_declarations(cls.on_nan, cls.on_stale, cls.__qualname__)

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
