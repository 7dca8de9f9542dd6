"""Validators for arrays at public boundaries.

Each ``check_*`` converts its input to ``float64``, checks it and returns it, or raises
:class:`trocar.errors.ValidationError` (a ``ValueError``) whose message names the argument,
the value received and what is allowed. Inside the library, data that passed a check is
trusted.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.errors import ValidationError


def _short(value) -> str:
    """A compact text of a value for an error message."""
    text = np.array2string(np.asarray(value), precision=6, threshold=12, separator=", ")
    return text if len(text) <= 200 else text[:197] + "..."


def check_array(value, name: str, shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    """Return ``value`` as a finite float64 array, optionally of a given shape.

    Parameters
    ----------
    value : array-like
    name : str
        Argument name used in the error message.
    shape : tuple of int or None, optional
        Expected shape; ``None`` entries match any length.

    Raises
    ------
    ValidationError
        If the value is not numeric, has the wrong shape, or holds NaN or infinity.
    """
    if type(value) is np.ndarray and value.dtype == np.float64:
        arr = value  # the common case on hot paths: no conversion
    else:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"Expected {name} to be a numeric array, got {value!r}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, arr.shape))
        if not ok:
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
            raise ValidationError(f"Expected {name} with shape {want}, got {arr.shape}")
    if arr.size <= 16:  # small arrays: scalar checks beat a ufunc call by ~1 us
        finite = all(map(math.isfinite, arr.ravel().tolist()))
    else:
        finite = bool(np.isfinite(arr).all())
    if not finite:
        raise ValidationError(f"Expected {name} to be finite, got {_short(arr)}")
    return arr


def check_vector(value, name: str, size: int = 3) -> np.ndarray:
    """Return a finite float64 vector of shape ``(size,)``."""
    if (
        type(value) is np.ndarray
        and value.dtype == np.float64
        and value.shape == (size,)
        and all(map(math.isfinite, value.tolist()))
    ):
        return value  # fast path, once per servo tick per input
    return check_array(value, name, (size,))


def check_points(value, name: str, dim: int = 3) -> np.ndarray:
    """Return finite points of shape ``(dim,)`` or ``(N, dim)``."""
    arr = check_array(value, name)
    if arr.ndim not in (1, 2) or arr.shape[-1] != dim:
        raise ValidationError(f"Expected {name} with shape ({dim},) or (N, {dim}), got {arr.shape}")
    return arr


def check_unit_vector(value, name: str, size: int = 3, atol: float = 1e-6) -> np.ndarray:
    """Return a finite vector of unit length (within ``atol``), renormalised exactly.

    Raises
    ------
    ValidationError
        If the vector is zero or its norm differs from 1 by more than ``atol``.
    """
    arr = check_vector(value, name, size)
    norm = float(np.sqrt(arr @ arr))
    if abs(norm - 1.0) > atol:
        raise ValidationError(
            f"Expected {name} to be a unit vector (|{name}| = 1 within {atol:g}), got {_short(arr)} with norm "
            f"{norm:.6g}"
        )
    return arr / norm


def check_rotation_matrix(value, name: str = "R", atol: float = 1e-6) -> np.ndarray:
    """Return a finite 3x3 proper rotation matrix (orthonormal, det = +1 within ``atol``)."""
    R = check_array(value, name, (3, 3))
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > atol:
        raise ValidationError(
            f"Expected {name} to be orthonormal (max |R^T R - I| <= {atol:g}), got deviation {err:.3g}"
        )
    det = float(np.linalg.det(R))
    if det < 0:
        raise ValidationError(f"Expected {name} to be a proper rotation (det = +1), got det = {det:.6g} (a reflection)")
    return R


def check_transform(value, name: str = "T", atol: float = 1e-6) -> np.ndarray:
    """Return a finite 4x4 homogeneous rigid transform with a proper rotation block."""
    T = check_array(value, name, (4, 4))
    check_rotation_matrix(T[:3, :3], f"{name}[:3, :3]", atol)
    if np.max(np.abs(T[3] - [0.0, 0.0, 0.0, 1.0])) > atol:
        raise ValidationError(f"Expected the last row of {name} to be [0, 0, 0, 1], got {_short(T[3])}")
    return T


def check_positive(value, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float that is > 0 (or >= 0 with ``allow_zero``)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"Expected {name} to be a number, got {value!r}") from exc
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValidationError(f"Expected {name} {bound} and finite, got {value!r}")
    return x


def check_in_range(
    value, name: str, low: float, high: float, *, low_open: bool = False, high_open: bool = False
) -> float:
    """Return ``value`` as a float inside ``[low, high]`` (ends open if asked)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"Expected {name} to be a number, got {value!r}") from exc
    below = x <= low if low_open else x < low
    above = x >= high if high_open else x > high
    if not np.isfinite(x) or below or above:
        interval = ("(" if low_open else "[") + f"{low:g}, {high:g}" + (")" if high_open else "]")
        raise ValidationError(f"Expected {name} in {interval}, got {value!r}")
    return x


def check_choice(value, name: str, allowed: tuple) -> object:
    """Return ``value`` if it is one of ``allowed``, else raise naming the argument and the choices."""
    if value not in allowed:
        raise ValidationError(f"Expected {name} in {allowed}, got {value!r}")
    return value
