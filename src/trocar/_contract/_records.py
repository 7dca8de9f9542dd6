"""Port records: frozen dataclasses whose arrays are read-only.

A record is the value on one system's input or output: a frozen dataclass with frame- and
unit-bearing field names (``p_tip_world``, ``force_world``, ``t_capture_s``). Subclass
:class:`Record` and decorate with ``@dataclass(frozen=True)``; every ``numpy.ndarray`` field is
then stored as a read-only array that no one else holds a writeable reference to (a writeable
array, or a view, is copied first; an array that is already a frozen copy is kept), so a
consumer can neither change its producer's state nor be changed by it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
import weakref
from typing import Any

import numpy as np


def freeze_array(a: np.ndarray, *, copy: bool = True) -> np.ndarray:
    """A read-only array equal to ``a``.

    With ``copy`` (the default) the result shares memory with no writeable array: a writeable array or a view is
    copied first, an array that is already a frozen owner of its memory is returned as it is. ``copy=False`` marks
    ``a`` itself read-only and returns it, for an array the caller has just made and holds no other reference to
    (it saves the copy on a hot path; a caller that keeps a writeable alias must not use it).
    """
    if not copy:
        a.flags.writeable = False
        return a
    if a.flags.writeable or a.base is not None:
        a = a.copy()
        a.flags.writeable = False
    return a


#: A read-only NaN 3-vector: the value of a vector port with nothing to say yet (a tip not yet seen, a model tip
#: without a fit). One shared object: records may hold it without a copy, no one can write it.
NAN3: np.ndarray = np.full(3, np.nan)
NAN3.flags.writeable = False


def finite3(v) -> np.ndarray | None:
    """``v`` as a float64 ``(3,)`` array if it is one and finite, else ``None`` (never raises).

    For inputs that may be missing or bad on a live path (a dropped tracker sample, a NaN from a failed fit): the
    caller decides what an absent vector means. A float64 ``(3,)`` ndarray is returned as it is (no copy).
    """
    if v is None:
        return None
    if not (type(v) is np.ndarray and v.dtype == np.float64):
        try:
            v = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            return None
    if v.shape != (3,):
        return None
    x, y, z = v.tolist()
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return v
    return None


class Record:
    """Base of port records: freezes the ``ndarray`` fields of a frozen dataclass.

    Subclasses that define their own ``__post_init__`` call ``super().__post_init__()`` last.
    """

    def __post_init__(self):
        cls = type(self)
        names = cls.__dict__.get("_record_field_names")
        if names is None:  # cached on the class itself (not inherited: a subclass has its own fields)
            names = tuple(f.name for f in dataclasses.fields(self))
            type.__setattr__(cls, "_record_field_names", names)
        try:
            values = self.__dict__  # the fields themselves (a frozen dataclass without __slots__)
        except AttributeError:
            values = None
        if values is None:
            for name in names:
                v = getattr(self, name)
                if isinstance(v, _ndarray) and (v.flags.writeable or v.base is not None):
                    v = v.copy()
                    v.flags.writeable = False
                    object.__setattr__(self, name, v)
            return
        for name in names:
            v = values[name] if name in values else getattr(self, name)  # (an unset field raises as before)
            if isinstance(v, _ndarray) and (v.flags.writeable or v.base is not None):
                v = v.copy()
                v.flags.writeable = False
                values[name] = v


_ndarray = np.ndarray


def is_record_type(tp) -> bool:
    """True for a dataclass type (any dataclass; a port needs :func:`is_contract_record`)."""
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def is_contract_record(tp) -> bool:
    """True for a port record type: a :class:`Record` subclass that is a frozen dataclass.

    A plain dataclass is not one: its arrays stay writeable, so a consumer could change its
    producer's state. ``DiagramBuilder.add`` and :func:`trocar.system.testing.check_leaf_system`
    require this of every ``Inputs`` and ``Outputs``.
    """
    return (
        isinstance(tp, type)
        and issubclass(tp, Record)
        and dataclasses.is_dataclass(tp)
        and tp.__dataclass_params__.frozen
    )


def why_not_contract_record(tp) -> str | None:
    """``None`` for a port record type, else what is missing (for error messages)."""
    if not isinstance(tp, type):
        return f"{tp!r} is not a class"
    if not dataclasses.is_dataclass(tp):
        return f"{tp.__name__} is not a dataclass"
    if not issubclass(tp, Record):
        return f"{tp.__name__} does not subclass trocar.system.Record (its arrays would stay writeable)"
    if not tp.__dataclass_params__.frozen:
        return f"{tp.__name__} is not frozen (@dataclass(frozen=True))"
    return None


#: ``{record type: ((field, annotated type, constructor field), ...)}``: a type's annotations resolved once (with
#: ``from __future__ import annotations`` each resolution compiles every annotation string again; a diagram's build
#: asks for each port type several times).
_FIELD_TYPES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@typing.no_type_check
def record_fields(tp: type, *, derived: bool = False) -> dict[str, Any]:
    """``{field: annotated type}`` of a record type, in declaration order.

    Only the constructor's fields, unless ``derived`` (fields computed in ``__post_init__``,
    ``field(init=False)``, are output ports too but cannot be inputs).
    """
    fields = _FIELD_TYPES.get(tp)
    if fields is None:
        hints = typing.get_type_hints(tp)
        fields = tuple((f.name, hints.get(f.name, Any), f.init) for f in dataclasses.fields(tp))
        _FIELD_TYPES[tp] = fields
    return {name: hint for name, hint, init in fields if init or derived}


def _union_members(tp) -> tuple:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return (tp,)


def _member_fits(out_tp, in_tp) -> bool:
    if in_tp is Any or out_tp is Any:
        return True
    if out_tp is type(None) or in_tp is type(None):
        return out_tp is in_tp
    o = typing.get_origin(out_tp) or out_tp
    i = typing.get_origin(in_tp) or in_tp
    if i is float and o in (int, float):  # an int is accepted where a float is (not the reverse)
        return True
    try:
        return issubclass(o, i)
    except TypeError:
        return out_tp == in_tp


def type_fits(out_tp, in_tp) -> bool:
    """True if every value an output of type ``out_tp`` can hold is valid for ``in_tp``.

    ``X`` fits ``X | None``; ``X | None`` does not fit ``X``; ``int`` fits ``float``.
    """
    return all(any(_member_fits(o, i) for i in _union_members(in_tp)) for o in _union_members(out_tp))


def value_fits(value, tp) -> bool:
    """True if ``value`` is valid for a port of type ``tp`` (the check of a fixed input)."""
    return type_fits(type(value), tp)


def type_name(tp) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("numpy.", "np.").replace("typing.", "")


def records_equal(a, b) -> bool:
    """Value equality of records, arrays, tuples and scalars (NaN equals NaN; arrays elementwise)."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            return False
        return all(records_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and bool(
            np.array_equal(a, b, equal_nan=a.dtype.kind in "fc" and b.dtype.kind in "fc")
        )
    if isinstance(a, (tuple, list)):
        return isinstance(b, (tuple, list)) and len(a) == len(b) and all(records_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(records_equal(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return type(a) is type(b) and a == b


def all_finite(a) -> bool:
    """True if every element of a small float array (or a float) is finite (scalar checks: a
    ufunc call costs more for a 3-vector)."""
    if isinstance(a, np.ndarray):
        return all(map(math.isfinite, a.ravel().tolist())) if a.size <= 16 else bool(np.isfinite(a).all())
    return math.isfinite(a)


def check_finite(record, *names: str) -> None:
    """Raise ``ValidationError`` naming the first of the record's fields ``names`` (arrays or
    floats; ``None`` skipped) that holds a non-finite value."""
    for name in names:
        v = getattr(record, name)
        if v is None:
            continue
        if not all_finite(v):
            a = np.asarray(v, dtype=float)
            from trocar.errors import ValidationError

            raise ValidationError(f"Expected {type(record).__name__}.{name} to be finite, got {a.tolist()}")
