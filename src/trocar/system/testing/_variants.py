"""Bad inputs made from good ones: a NaN in one float field, sample times made old.

A *path* names one float leaf of an input record: a tuple of attribute names and tuple
indices, ``("frame", "t_capture_s")`` or ``("sample_times_s", 0)``. The leaves are the float
arrays (NaN goes into their first element) and the float scalars, in the record and in the
records and tuples nested in it; ``None``, integers, booleans, strings and integer arrays
(images) are not leaves.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

import numpy as np

Path = tuple  # of str (attribute) and int (tuple index)

#: A field holding a sample's own time, in s: ``t_capture_s``, ``t_wrist_sample_s``, ``time_s``,
#: and the elements of a tuple field such as ``sample_times_s``.
_STAMP = re.compile(r"^(t_[a-z0-9_]*_s|time_s|[a-z0-9_]*times_s)$")


def _is_record(value) -> bool:
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def leaves(value, path: Path = (), *, init_only: bool = False):
    """``(path, value)`` of every leaf of a record (nested records and tuples flattened);
    ``init_only``: the constructor's fields only (those a caller can set)."""
    if _is_record(value):
        for f in dataclasses.fields(value):
            if f.init or not init_only:
                yield from leaves(getattr(value, f.name), (*path, f.name), init_only=init_only)
    elif isinstance(value, tuple):
        for i, v in enumerate(value):
            yield from leaves(v, (*path, i), init_only=init_only)
    else:
        yield path, value


def _is_float_leaf(v) -> bool:
    if isinstance(v, np.ndarray):
        return v.dtype.kind == "f" and v.size > 0
    return isinstance(v, (float, np.floating))


def float_paths(record) -> list[Path]:
    """Paths of the float leaves of ``record`` (``[]`` for ``None``)."""
    if record is None:
        return []
    return [p for p, v in leaves(record, init_only=True) if _is_float_leaf(v)]


def path_name(path: Path) -> str:
    """The field a path ends in (the tuple's field for a tuple element): what an error names."""
    return next(p for p in reversed(path) if isinstance(p, str))


def dotted(path: Path) -> str:
    """``frame.t_capture_s``, ``sample_times_s[0]``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def stamp_paths(record) -> list[Path]:
    """Paths of the float scalar leaves that are sample times (see ``_STAMP``), finite ones only."""
    return [
        p
        for p in float_paths(record)
        if not isinstance(_get(record, p), np.ndarray) and _STAMP.match(path_name(p)) and np.isfinite(_get(record, p))
    ]


def _get(value, path: Path):
    for p in path:
        value = value[p] if isinstance(p, int) else getattr(value, p)
    return value


def _replace(value, path: Path, fn) -> Any:
    if not path:
        return fn(value)
    head, rest = path[0], path[1:]
    if isinstance(head, int):
        items = list(value)
        items[head] = _replace(items[head], rest, fn)
        return type(value)(items)
    return dataclasses.replace(value, **{head: _replace(getattr(value, head), rest, fn)})


def _nan(v):
    if isinstance(v, np.ndarray):
        a = np.array(v, dtype=v.dtype)
        a.flat[0] = np.nan
        return a
    return float("nan")


def with_nan(record, path: Path):
    """A copy of ``record`` with the float leaf at ``path`` NaN (an array: its first element)."""
    return _replace(record, path, _nan)


def with_stamps_shifted(record, paths, dt_s: float):
    """A copy of ``record`` with each sample time at ``paths`` moved by ``dt_s`` (negative: older)."""
    for p in paths:
        record = _replace(record, p, lambda v: float(v) + dt_s)
    return record
