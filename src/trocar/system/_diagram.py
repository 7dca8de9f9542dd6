"""Diagrams: leaf systems wired by port name, checked when built.

::

    builder = DiagramBuilder()
    builder.add("sensor", WristSensorSystem(rng, rate_hz=100.0))
    builder.add("controller", TipControllerSystem(controller, rate_hz=100.0))
    builder.connect("sensor.p_wrist_world", "controller.p_wrist_world")   # field to field
    builder.connect("operator", "sensor")                                 # every same-named field
    builder.connect("sensor", "controller.wrench")                        # a whole record into a field
    builder.fix_input("controller.p_port_world", PORT_WORLD)              # a constant input
    diagram = builder.build()

``add()`` takes only a :class:`~trocar.system.LeafSystem` whose ``Inputs`` (or ``None``) and
``Outputs`` are contract records (frozen :class:`~trocar.system.Record` dataclasses).
``build()`` checks every connection before anything runs (python-control's ``interconnect``
checks signal names the same way): both ends exist, the output's type fits the input's
(``X`` fits ``X | None``, not the reverse), no input is driven twice, every input without a
default is connected or fixed, and a field-to-field connection does not silently change frame
or unit (``p_tip_camera`` into ``p_tip_world`` is refused: the last token of both names is a
frame or unit and they differ). A :class:`WiringError` names both ends.

The built :class:`Diagram` holds the latest output of each system (sample and hold) and steps
one system at a time on an executor's request (:meth:`Diagram.step`); which system steps when
is the executor's business (:mod:`trocar.system._executor`), so the same diagram runs under
the simulated clock and, later, under a wall clock. Within one instant systems step in the
order they were added, and a system reads the latest outputs: those stepped earlier in the same
instant, and the held ones of those added after it.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar._contract._leaf import GeneratorSnapshot, LeafSystem, check_rate
from trocar._contract._records import (
    Record,
    freeze_array,
    record_fields,
    type_fits,
    type_name,
    value_fits,
    why_not_contract_record,
)
from trocar.errors import ValidationError

#: Last tokens of a port name that say its frame or unit; two connected fields must agree on it.
FRAME_AND_UNIT_TOKENS = frozenset(
    {
        "world",
        "camera",
        "left",
        "right",
        "tool",
        "robot",
        "base",
        "port",
        "tracker",
        "model",
        "image",
        "m",
        "mm",
        "s",
        "ms",
        "rad",
        "deg",
        "n",
        "nm",
        "hz",
        "px",
    }
)

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class WiringError(ValidationError):
    """A diagram that cannot be built: names both ends of the bad connection."""


@dataclass(frozen=True)
class _Link:
    src: str
    src_port: str | None  # None: the whole output record
    dst: str
    dst_port: str
    triggers: bool = True  # False: a sampled input (read when the destination steps; never makes it pending)

    def describe(self) -> str:
        return f"{self.src + ('.' + self.src_port if self.src_port else '')} -> {self.dst}.{self.dst_port}"


def _split(ref: str, what: str) -> tuple[str, str | None]:
    if not isinstance(ref, str) or ref.count(".") > 1 or not ref:
        raise WiringError(f"Expected {what} as 'system' or 'system.port', got {ref!r}")
    name, _, port = ref.partition(".")
    return name, (port or None)


class DiagramBuilder:
    """Collects systems and connections; :meth:`build` checks them and returns a :class:`Diagram`."""

    def __init__(self):
        self._systems: dict[str, LeafSystem] = {}
        self._links: list[tuple[_Link, str]] = []  # (link, how it was asked for)
        self._pending_by_name: list[tuple[str, str]] = []
        self._fixed: dict[tuple[str, str], Any] = {}

    def add(self, name: str, system: LeafSystem) -> LeafSystem:
        """Add ``system`` under ``name`` (an identifier, unique); return it."""
        if not isinstance(name, str) or not _NAME.match(name):
            raise WiringError(f"Expected a system name that is an identifier (letters, digits, _), got {name!r}")
        if name in self._systems:
            raise WiringError(f"Expected a new system name, got {name!r} twice")
        if not isinstance(system, LeafSystem):
            raise WiringError(
                f"Expected system {name!r} to be a LeafSystem (trocar.system.LeafSystem subclass), got "
                f"{type(system).__name__}"
            )
        why = why_not_contract_record(system.output_type())
        if why:
            raise WiringError(
                f"Expected system {name!r} to declare an Outputs record type (a frozen Record dataclass): {why}"
            )
        it = system.input_type()
        if it is not None and (why := why_not_contract_record(it)):
            raise WiringError(
                f"Expected system {name!r} to declare an Inputs record type (a frozen Record dataclass) or None: {why}"
            )
        check_rate(getattr(system, "rate_hz", None), f"rate_hz of system {name!r}")
        self._systems[name] = system
        return system

    def connect(self, src: str, dst: str, *, triggers: bool = True) -> None:
        """Wire an output to an input.

        ``connect("a.x", "b.y")``: output field ``x`` of ``a`` into input field ``y`` of ``b``;
        ``connect("a", "b.y")``: the whole output record of ``a`` into field ``y``;
        ``connect("a", "b")``: every input field of ``b`` from the output field of ``a`` of the same name.

        ``triggers=False`` makes the input *sampled*: an event-driven ``b`` reads the latest value when something
        else steps it, but a new output of ``a`` does not make it pending. A feedback path between event-driven
        blocks needs one (the safety monitor's held setpoint back into the setpoint request: otherwise each
        update would step the chain again); so does a value latched beside a trigger (a tracked surface read with
        each tracker frame).
        """
        if not isinstance(triggers, bool):
            raise WiringError(f"Expected triggers a bool, got {triggers!r}")
        s, sp = _split(src, "a connection's source")
        d, dp = _split(dst, "a connection's destination")
        if dp is None:
            if sp is not None:
                raise WiringError(
                    f"Expected a destination port for source port {src!r} (as 'system.port'), got {dst!r}"
                )
            if not triggers:
                raise WiringError(
                    f"Expected a destination port for a sampled connection (as 'system.port'), got {dst!r}"
                )
            self._pending_by_name.append((s, d))
            return
        self._links.append((_Link(s, sp, d, dp, triggers), f"{src} -> {dst}"))

    def fix_input(self, dst: str, value: Any) -> None:
        """Hold the input port ``dst`` (``"system.port"``) at a constant ``value``."""
        d, dp = _split(dst, "a fixed input")
        if dp is None:
            raise WiringError(f"Expected a fixed input as 'system.port', got {dst!r}")
        if (d, dp) in self._fixed:
            raise WiringError(f"Expected input {dst} fixed once, got it twice")
        self._fixed[(d, dp)] = freeze_array(value) if isinstance(value, np.ndarray) else value

    # ------------------------------------------------------------------ checks

    def _system(self, name: str, link: str, end: str) -> LeafSystem:
        if name not in self._systems:
            known = ", ".join(self._systems) or "(none)"
            raise WiringError(f"Cannot connect {link}: no system named {name!r} at the {end} (systems: {known})")
        return self._systems[name]

    def _expand_by_name(self) -> list[tuple[_Link, str]]:
        out = []
        for s, d in self._pending_by_name:
            how = f"{s} -> {d}"
            src, dst = self._system(s, how, "source"), self._system(d, how, "destination")
            if dst.input_type() is None:
                raise WiringError(f"Cannot connect {how}: {d!r} has no inputs")
            outs = record_fields(src.output_type(), derived=True)
            names = [f for f in record_fields(dst.input_type()) if f in outs]
            if not names:
                raise WiringError(
                    f"Cannot connect {how} by name: no input of {d!r} ({', '.join(record_fields(dst.input_type()))}) "
                    f"is named like an output of {s!r} ({', '.join(outs)})"
                )
            out += [(_Link(s, f, d, f), how) for f in names]
        return out

    def build(self) -> Diagram:
        """Check every connection and return the diagram (raises :class:`WiringError`)."""
        links = self._links + self._expand_by_name()
        driven: dict[tuple[str, str], str] = {}
        for link, how in links:
            src = self._system(link.src, how, "source")
            dst = self._system(link.dst, how, "destination")
            it = dst.input_type()
            if it is None:
                raise WiringError(f"Cannot connect {how}: {link.dst!r} has no inputs (a source)")
            ins = record_fields(it)
            outs = record_fields(src.output_type(), derived=True)
            if link.dst_port not in ins:
                raise WiringError(
                    f"Cannot connect {how}: {link.dst!r} has no input port {link.dst_port!r} (inputs: {', '.join(ins)})"
                )
            if link.src_port is None:
                out_tp = src.output_type()
            elif link.src_port not in outs:
                raise WiringError(
                    f"Cannot connect {how}: {link.src!r} has no output port {link.src_port!r} (outputs: "
                    f"{', '.join(outs)})"
                )
            else:
                out_tp = outs[link.src_port]
            in_tp = ins[link.dst_port]
            if not type_fits(out_tp, in_tp):
                raise WiringError(
                    f"Cannot connect {how}: output type {type_name(out_tp)} does not fit input type {type_name(in_tp)}"
                )
            if link.src_port is not None:
                a, b = link.src_port.rsplit("_", 1)[-1].lower(), link.dst_port.rsplit("_", 1)[-1].lower()
                if a != b and a in FRAME_AND_UNIT_TOKENS and b in FRAME_AND_UNIT_TOKENS:
                    raise WiringError(
                        f"Cannot connect {how}: the frame or unit changes ({a!r} -> {b!r}); convert it in a system of "
                        "its own"
                    )
            key = (link.dst, link.dst_port)
            if key in driven or key in self._fixed:
                first = driven.get(key, "a fixed value")
                raise WiringError(
                    f"Cannot connect {how}: input {link.dst}.{link.dst_port} is already driven by {first}"
                )
            driven[key] = link.describe()
        for (d, dp), value in self._fixed.items():
            dst = self._system(d, f"fixed {d}.{dp}", "destination")
            if dst.input_type() is None or dp not in record_fields(dst.input_type()):
                raise WiringError(f"Cannot fix input {d}.{dp}: {d!r} has no input port {dp!r}")
            in_tp = record_fields(dst.input_type())[dp]
            if not value_fits(value, in_tp):
                raise WiringError(
                    f"Cannot fix input {d}.{dp}: a value of type {type(value).__name__} does not fit input type "
                    f"{type_name(in_tp)}"
                )
        for name, system in self._systems.items():
            it = system.input_type()
            if it is None:
                continue
            for f in dataclasses.fields(it):
                if not f.init:
                    continue
                has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
                if (name, f.name) not in driven and (name, f.name) not in self._fixed and not has_default:
                    raise WiringError(
                        f"Input {name}.{f.name} is not connected (connect an output to it or fix_input it)"
                    )
        return Diagram(dict(self._systems), [l for l, _ in links], dict(self._fixed))


def _fast_input_record(tp: type) -> bool:
    """True if an input record of type ``tp`` can be made without its ``__init__``: a :class:`Record` dataclass whose
    ``__post_init__`` is :class:`Record`'s own (no validation or derived field of its own), every field a constructor
    field, instances with a ``__dict__`` (no ``__slots__``)."""
    return (
        getattr(tp, "__post_init__", None) is Record.__post_init__
        and all(f.init for f in dataclasses.fields(tp))
        and getattr(tp, "__dictoffset__", 0) != 0
    )


#: The generated steps' code by source text: what differs between two builds of one diagram (the systems, the
#: fixed values) is in each step's namespace, not in its source, so the compiled code is shared.
_STEP_CODE: dict[str, Any] = {}


class _Slot:
    """One system of a built diagram, its wiring resolved once: where each input port is read from, the constant and
    default values, which event-driven systems a new output wakes, and the step that does all of it.

    The step (:meth:`Diagram.step`, :meth:`Diagram.stepper`) builds the input record and stores the output. The
    input record of a plain :class:`Record` type (:func:`_fast_input_record`) is made without running its
    ``__init__`` and ``__post_init__``: its values are the held outputs' fields, whose arrays those records already
    froze and own (``Record.__post_init__`` copies a writeable array or a view when a record is made, and
    :meth:`Diagram.reset` checks every initial output), and the fixed inputs, frozen by ``fix_input``. So the record
    holds exactly the objects its constructor would have kept, and no array is copied or re-checked per step.
    """

    __slots__ = ("name", "index", "system", "inputs_type", "output_type", "links", "base", "fast", "dependents")

    def __init__(self, name: str, index: int, system: LeafSystem):
        self.name, self.index, self.system = name, index, system
        self.inputs_type = system.input_type()
        self.output_type = system.output_type()
        self.links: tuple = ()
        self.base: dict[str, Any] = {}
        self.fast = False
        self.dependents: tuple[str, ...] = ()


class Diagram:
    """Built systems and their wiring; holds each system's latest output (sample and hold).

    Executors drive it through :meth:`step` (one system at time ``t``; :meth:`stepper` gives the same step as a
    callable, resolved once), :meth:`is_pending` (an event-driven system whose sources produced new samples) and
    :meth:`inject` (an external sample arriving, for the wall-clock executor's boundary inputs).
    """

    def __init__(self, systems: dict[str, LeafSystem], links: list[_Link], fixed: dict[tuple[str, str], Any]):
        self._systems = systems
        self.names: tuple[str, ...] = tuple(systems)
        self._index = {n: i for i, n in enumerate(self.names)}
        self._slots = [_Slot(n, i, s) for i, (n, s) in enumerate(systems.items())]
        inputs: dict[str, list[tuple[str, int, str | None]]] = {n: [] for n in systems}
        dependents: dict[str, list[str]] = {n: [] for n in systems}
        for link in links:
            inputs[link.dst].append((link.dst_port, self._index[link.src], link.src_port))
            if systems[link.dst].rate_hz is None and link.triggers and link.dst not in dependents[link.src]:
                dependents[link.src].append(link.dst)
        fixed_by: dict[str, dict[str, Any]] = {n: {} for n in systems}
        for (d, dp), v in fixed.items():
            fixed_by[d][dp] = v
        for slot in self._slots:
            slot.links = tuple(inputs[slot.name])
            slot.dependents = tuple(dependents[slot.name])
            tp = slot.inputs_type
            if tp is None:
                continue
            slot.base = dict(fixed_by[slot.name])
            slot.fast = _fast_input_record(tp)
            if slot.fast:
                driven = set(slot.base) | {port for port, _, _ in slot.links}
                for f in dataclasses.fields(tp):
                    if f.name in driven:
                        continue
                    if f.default_factory is not dataclasses.MISSING:  # a fresh default each step: the constructor
                        slot.fast = False
                        break
                    slot.base[f.name] = f.default
        self._generators = []
        seen = set()
        for s in systems.values():
            rng = getattr(s, "rng", None)
            if rng is not None and id(rng) not in seen:
                seen.add(id(rng))
                self._generators.append(GeneratorSnapshot(rng))
        # the held state: containers made once (the steppers hold them), refilled by reset()
        n = len(self.names)
        self._held: list[Any] = [None] * n
        self._time_of: list[float] = [-math.inf] * n
        self._count: list[int] = [0] * n
        self._pending: set[str] = set()
        self._steppers = [self._make_stepper(slot) for slot in self._slots]
        self._stepper_by_name = dict(zip(self.names, self._steppers))
        self._init_state()

    def _init_state(self) -> None:
        for slot in self._slots:
            out = slot.system.initial_output()
            self._check_output(slot.name, out, "initial_output()")
            self._check_frozen(slot.name, out)
            self._held[slot.index] = out
        n = len(self.names)
        self._time_of[:] = [-math.inf] * n
        self._count[:] = [0] * n
        self._pending.clear()

    def _check_output(self, name: str, out: Any, what: str) -> None:
        tp = self._systems[name].output_type()
        if not isinstance(out, tp):
            raise ValidationError(f"Expected {name}.{what} to return a {tp.__name__}, got {type(out).__name__}")

    def _check_frozen(self, name: str, out: Any) -> None:
        """Refuse an initial output with a writeable array: its record type skipped ``Record.__post_init__``, so its
        arrays would reach the consumers' input records unfrozen (checked once per build and reset, not per step)."""
        for f in dataclasses.fields(out):
            v = getattr(out, f.name, None)
            if isinstance(v, np.ndarray) and v.flags.writeable:
                raise ValidationError(
                    f"Expected {name}.initial_output().{f.name} to be read-only (a Record's arrays are frozen; does "
                    f"{type(out).__name__}.__post_init__ call super().__post_init__()?), got a writeable array"
                )

    def _make_stepper(self, slot: _Slot):
        """``step(t)`` of one system, generated once at build (as ``dataclasses`` generates ``__init__``): the input
        record's values read straight from the held outputs' fields (one expression per port, no loop over the
        wiring), the system stepped, its output checked and stored, the event-driven systems it feeds marked.
        ``step.make_inputs()`` builds the input record alone (:meth:`inputs_of`)."""
        tp = slot.inputs_type
        env: dict[str, Any] = {
            "system_step": slot.system.step,
            "out_type": slot.output_type,
            "check_output": self._check_output,
            "held": self._held,
            "time_of": self._time_of,
            "count": self._count,
            "pending": self._pending,
            "tp": tp,
            "new": object.__new__,
            "set_dict": object.__setattr__,
            "name": slot.name,
        }
        if tp is None:
            make = ["    r = None"]
        else:
            items = []
            for k, (port, value) in enumerate(slot.base.items()):
                env[f"base_{k}"] = value
                items.append(f"{port!r}: base_{k}")
            for port, src, src_port in slot.links:  # ports and fields are identifiers (checked by build)
                items.append(f"{port!r}: held[{src}]" + (f".{src_port}" if src_port is not None else ""))
            values = "{" + ", ".join(items) + "}"
            if slot.fast:
                make = ["    r = new(tp)", f'    set_dict(r, "__dict__", {values})']
            else:
                make = [f"    r = tp(**{values})"]
        i = slot.index
        lines = [
            "def make_inputs():",
            *make,
            "    return r",
            "def step(t):",
            *make,
            "    out = system_step(t, r)",
            "    if type(out) is not out_type:",
            '        check_output(name, out, "step()")',
            f"    count[{i}] += 1",
            f"    held[{i}] = out",
            f"    time_of[{i}] = t",
        ]
        if slot.system.rate_hz is None:  # only event-driven systems are ever pending
            lines.append("    pending.discard(name)")
        lines += [f"    pending.add({d!r})" for d in slot.dependents]
        lines.append("    return out")
        source = "\n".join(lines)
        code = _STEP_CODE.get(source)
        if code is None:  # compiled once per shape of wiring (a study builds the same diagram for every trial)
            code = _STEP_CODE[source] = compile(source, f"<diagram step of {slot.name}>", "exec")
        exec(code, env)
        step = env["step"]
        step.make_inputs = env["make_inputs"]  # type: ignore[attr-defined]
        return step

    def system(self, name: str) -> LeafSystem:
        """The system added under ``name``."""
        if name not in self._systems:
            raise ValidationError(
                f"Expected the name of a system of this diagram ({', '.join(self.names)}), got {name!r}"
            )
        return self._systems[name]

    def rate_hz(self, name: str) -> float | None:
        return self.system(name).rate_hz

    def output(self, name: str) -> Any:
        """Latest output record of ``name`` (its initial output before its first step)."""
        self.system(name)
        return self._held[self._index[name]]

    def output_time(self, name: str) -> float:
        """Time of ``name``'s latest output (``-inf`` before its first step or sample)."""
        self.system(name)
        return self._time_of[self._index[name]]

    def steps_of(self, name: str) -> int:
        """How many times ``name`` has stepped."""
        self.system(name)
        return self._count[self._index[name]]

    def is_pending(self, name: str) -> bool:
        """True if ``name`` is event-driven and one of its sources has a sample it has not read."""
        return name in self._pending

    def inputs_of(self, name: str) -> Any:
        """The input record ``name`` would read now (``None`` for a source)."""
        self.system(name)
        return self._steppers[self._index[name]].make_inputs()

    def stepper(self, name: str):
        """``step(t)``: :meth:`step` of system ``name``, its wiring resolved once (an executor's inner loop)."""
        self.system(name)
        return self._stepper_by_name[name]

    def step(self, name: str, t: float) -> Any:
        """Step system ``name`` at time ``t`` on its current inputs; store and return its output."""
        return self._stepper_by_name[name](t)

    def inject(self, name: str, t: float, outputs: Any) -> None:
        """Set the output of an event-driven source (no inputs) from outside: an arriving sample."""
        system = self.system(name)
        if system.rate_hz is not None or system.input_type() is not None:
            raise ValidationError(
                "Expected an event-driven source without inputs to inject into, got "
                f"{name!r} (rate_hz={system.rate_hz!r})"
            )
        self._check_output(name, outputs, "injected sample")
        i = self._index[name]
        self._held[i] = outputs
        self._time_of[i] = t
        for d in self._slots[i].dependents:
            self._pending.add(d)

    def reset(self) -> None:
        """Reset every system and the held outputs; generators back to where they were at build."""
        for s in self._systems.values():
            s.reset()
        for g in self._generators:
            g.restore()
        self._init_state()
