"""Make every wall-clock read fail while a step runs (the ``no_clock_read`` check)."""

from __future__ import annotations

import contextlib
import datetime as _datetime
import sys
import time as _time

_CLOCKS = ("time", "time_ns", "perf_counter", "perf_counter_ns", "monotonic", "monotonic_ns", "process_time")


class ClockRead(RuntimeError):
    """Raised by a wall-clock function called inside a checked step."""


def _raiser(name: str, reads: list):
    def read(*args, **kwargs):
        reads.append(name)
        raise ClockRead(f"{name}() called inside step(): time comes in as the step's t")

    return read


def _patched_datetime(reads: list):
    class _DateTime(_datetime.datetime):
        @classmethod
        def now(cls, tz=None):
            reads.append("datetime.now")
            raise ClockRead("datetime.now() called inside step(): time comes in as the step's t")

        @classmethod
        def utcnow(cls):
            reads.append("datetime.utcnow")
            raise ClockRead("datetime.utcnow() called inside step(): time comes in as the step's t")

        @classmethod
        def today(cls):
            reads.append("datetime.today")
            raise ClockRead("datetime.today() called inside step(): time comes in as the step's t")

    return _DateTime


@contextlib.contextmanager
def no_clock_reads(cls: type):
    """Within the block, the clock functions of :mod:`time` and ``datetime.datetime.now`` raise
    :class:`ClockRead` and are listed in the yielded list (also when the step catches the
    error). Names bound at import (``from time import perf_counter``) in the modules of ``cls``
    and of its bases are replaced too."""
    reads: list[str] = []
    originals = {name: getattr(_time, name) for name in _CLOCKS}
    fakes = {name: _raiser(f"time.{name}", reads) for name in _CLOCKS}
    by_identity = {id(f): fakes[n] for n, f in originals.items()}
    fake_dt = _patched_datetime(reads)
    by_identity[id(_datetime.datetime)] = fake_dt
    undo: list[tuple[object, str, object]] = []
    modules = {sys.modules.get(c.__module__) for c in cls.__mro__} - {None}
    try:
        for name, fake in fakes.items():
            undo.append((_time, name, originals[name]))
            setattr(_time, name, fake)
        undo.append((_datetime, "datetime", _datetime.datetime))
        _datetime.datetime = fake_dt
        for module in modules:
            for key, value in list(vars(module).items()):
                if id(value) in by_identity:
                    undo.append((module, key, value))
                    setattr(module, key, by_identity[id(value)])
        yield reads
    finally:
        for obj, name, value in reversed(undo):
            setattr(obj, name, value)
