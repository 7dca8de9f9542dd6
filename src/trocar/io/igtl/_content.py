"""Bodies of the small OpenIGTLink message types: TRANSFORM, POSITION, POINT, STRING, STATUS
(OpenIGTLink specification, protocol version 2/3 message pages). Values are in wire units (mm).

Each class packs its content (``pack() -> bytes``) and decodes it (``unpack(content)``), checking every
size against the content's length before slicing and raising :class:`MalformedBodyError` (or
:class:`NonRigidTransformError`) for what does not fit.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from trocar._validation import check_array
from trocar.errors import ValidationError
from trocar.io.igtl._errors import MalformedBodyError, NonRigidTransformError
from trocar.io.igtl._header import ENCODING_ASCII, ENCODING_UTF8

#: Default tolerance on ``max |R^T R - I|`` of a received TRANSFORM: three orders of magnitude above
#: float32 rounding (~1e-7, the wire's precision) and 0.01 mm of scale error at 100 mm (assumption).
DEFAULT_RIGID_ATOL = 1e-4

_F12 = struct.Struct(">12f")
_POINT = struct.Struct(">64s32s4B3ff20s")
_STATUS_HEAD = struct.Struct(">Hq20s")

#: STATUS codes of the specification (``igtl_status.h``).
STATUS_CODES = {
    0: "INVALID",
    1: "OK",
    2: "UNKNOWN_ERROR",
    3: "PANICK_MODE",
    4: "NOT_FOUND",
    5: "ACCESS_DENIED",
    6: "BUSY",
    7: "TIME_OUT",
    8: "OVERFLOW",
    9: "CHECKSUM_ERROR",
    10: "CONFIG_ERROR",
    11: "RESOURCE_ERROR",
    12: "UNKNOWN_INSTRUCTION",
    13: "NOT_READY",
    14: "MANUAL_MODE",
    15: "DISABLED",
    16: "NOT_PRESENT",
    17: "UNKNOWN_VERSION",
    18: "HARDWARE_FAILURE",
    19: "SHUT_DOWN",
}


@njit(cache=True, nogil=True)
def _transform_from_wire(v, out):  # pragma: no cover - numba
    """Fill ``out`` (4x4) from the wire's 12 values (rotation by columns, then t); return
    ``(all finite, max |R^T R - I|, det R)``."""
    finite = True
    for k in range(12):
        if not np.isfinite(v[k]):
            finite = False
    for c in range(4):
        for r in range(3):
            out[r, c] = v[3 * c + r]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0
    err = 0.0
    for i in range(3):
        for j in range(3):
            d = out[0, i] * out[0, j] + out[1, i] * out[1, j] + out[2, i] * out[2, j] - (1.0 if i == j else 0.0)
            err = max(err, abs(d))
    det = (
        out[0, 0] * (out[1, 1] * out[2, 2] - out[2, 1] * out[1, 2])
        - out[0, 1] * (out[1, 0] * out[2, 2] - out[2, 0] * out[1, 2])
        + out[0, 2] * (out[1, 0] * out[2, 1] - out[2, 0] * out[1, 1])
    )
    return finite, err, det


def _name(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", errors="replace")


def _fixed(text: str, size: int, what: str) -> bytes:
    raw = str(text).encode("utf-8")
    if len(raw) > size:
        raise ValidationError(f"Expected {what} of at most {size} bytes, got {text!r} ({len(raw)} bytes)")
    return raw


def _expect_size(content, size: int, what: str) -> None:
    if len(content) != size:
        raise MalformedBodyError(f"Expected a {size}-byte {what} body, got {len(content)} bytes")


@dataclass(frozen=True)
class Transform:
    """A 4x4 homogeneous transform, translation in mm. Wire order: the rotation by columns, then t."""

    matrix: np.ndarray
    TYPE = "TRANSFORM"

    def pack(self) -> bytes:
        T = check_array(self.matrix, "matrix", (4, 4))
        return _F12.pack(*T[:3, 0], *T[:3, 1], *T[:3, 2], *T[:3, 3])

    @classmethod
    def unpack(cls, content, rigid_atol: float | None = DEFAULT_RIGID_ATOL) -> Transform:
        """Decode and check: finite, and (unless ``rigid_atol`` is None) ``max |R^T R - I| <= rigid_atol``, det > 0."""
        _expect_size(content, 48, "TRANSFORM")
        v = np.frombuffer(content, dtype=">f4").astype(np.float64)
        T = np.empty((4, 4))
        finite, err, det = _transform_from_wire(v, T)
        if not finite:
            raise NonRigidTransformError(f"Expected a finite TRANSFORM, got {v.tolist()}")
        if rigid_atol is not None:
            if err > rigid_atol:
                raise NonRigidTransformError(
                    f"Expected a rigid TRANSFORM: rotation orthonormal within {rigid_atol:g} "
                    f"(max |R^T R - I|), got deviation {err:.3g}"
                )
            if det < 0:
                raise NonRigidTransformError(
                    f"Expected a rigid TRANSFORM: a proper rotation (det = +1), got det = {det:.6g} (a reflection)"
                )
        return cls(T)


@dataclass(frozen=True)
class Position:
    """A position (mm) and unit quaternion ``(x, y, z, w)``; the wire holds 12, 24 or 28 bytes."""

    position: np.ndarray
    quaternion_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    TYPE = "POSITION"

    def pack(self) -> bytes:
        p = check_array(self.position, "position", (3,))
        q = check_array(self.quaternion_xyzw, "quaternion_xyzw", (4,))
        return struct.pack(">7f", *p, *q)

    @classmethod
    def unpack(cls, content) -> Position:
        n = len(content)
        if n not in (12, 24, 28):
            raise MalformedBodyError(f"Expected a 12-, 24- or 28-byte POSITION body, got {n} bytes")
        v = np.frombuffer(content, dtype=">f4").astype(np.float64)
        if not np.all(np.isfinite(v)):
            raise MalformedBodyError(f"Expected a finite POSITION, got {v.tolist()}")
        if n == 12:
            q = np.array([0.0, 0.0, 0.0, 1.0])
        elif n == 24:  # x, y, z of the quaternion; w >= 0 from the unit norm
            q = np.append(v[3:6], np.sqrt(max(0.0, 1.0 - float(v[3:6] @ v[3:6]))))
        else:
            q = v[3:7]
        return cls(v[:3], q)


@dataclass(frozen=True)
class PointItem:
    """One fiducial of a POINT message (position in mm, diameter in mm, RGBA 0-255)."""

    name: str
    position: np.ndarray
    group: str = ""
    rgba: tuple[int, int, int, int] = (255, 255, 0, 255)
    diameter: float = 0.0
    owner: str = ""


@dataclass(frozen=True)
class Points:
    """A POINT message: any number of 136-byte fiducials."""

    items: tuple[PointItem, ...]
    TYPE = "POINT"

    def pack(self) -> bytes:
        out = []
        for i, it in enumerate(self.items):
            p = check_array(it.position, f"items[{i}].position", (3,))
            rgba = tuple(int(c) for c in it.rgba)
            if len(rgba) != 4 or not all(0 <= c <= 255 for c in rgba):
                raise ValidationError(f"Expected items[{i}].rgba to be 4 integers in [0, 255], got {it.rgba!r}")
            out.append(
                _POINT.pack(
                    _fixed(it.name, 64, "a point name"),
                    _fixed(it.group, 32, "a point group"),
                    *rgba,
                    *p,
                    float(it.diameter),
                    _fixed(it.owner, 20, "a point owner"),
                )
            )
        return b"".join(out)

    @classmethod
    def unpack(cls, content) -> Points:
        if len(content) % _POINT.size:
            raise MalformedBodyError(f"Expected a POINT body of a multiple of {_POINT.size} bytes, got {len(content)}")
        items = []
        for off in range(0, len(content), _POINT.size):
            name, group, r, g, b, a, x, y, z, d, owner = _POINT.unpack_from(content, off)
            p = np.array([x, y, z])
            if not np.all(np.isfinite(p)) or not np.isfinite(d):
                raise MalformedBodyError(f"Expected finite POINT coordinates, got {p.tolist()} (diameter {d})")
            items.append(PointItem(_name(name), p, _name(group), (r, g, b, a), float(d), _name(owner)))
        return cls(tuple(items))


@dataclass(frozen=True)
class String:
    """A STRING message: any Unicode text (sent as US-ASCII when it is ASCII, else UTF-8)."""

    text: str
    TYPE = "STRING"

    def pack(self) -> bytes:
        ascii_ = self.text.isascii()
        raw = self.text.encode("ascii" if ascii_ else "utf-8")
        if len(raw) > 0xFFFF:
            raise ValidationError(f"Expected a STRING of at most 65535 bytes, got {len(raw)} bytes")
        return struct.pack(">HH", ENCODING_ASCII if ascii_ else ENCODING_UTF8, len(raw)) + raw

    @classmethod
    def unpack(cls, content) -> String:
        if len(content) < 4:
            raise MalformedBodyError(f"Expected a STRING body of at least 4 bytes, got {len(content)}")
        enc, n = struct.unpack_from(">HH", content, 0)
        if 4 + n != len(content):
            raise MalformedBodyError(f"Expected a STRING of {n} bytes after the 4-byte header, got {len(content) - 4}")
        if enc not in (ENCODING_ASCII, ENCODING_UTF8):
            raise MalformedBodyError(f"Expected STRING encoding 3 (US-ASCII) or 106 (UTF-8), got {enc}")
        raw = bytes(content[4:])
        try:
            return cls(raw.decode("ascii" if enc == ENCODING_ASCII else "utf-8"))
        except UnicodeDecodeError:
            raise MalformedBodyError(
                f"Expected a valid {'ASCII' if enc == ENCODING_ASCII else 'UTF-8'} STRING, got {raw[:40]!r}"
            ) from None


@dataclass(frozen=True)
class Status:
    """A STATUS message: ``code`` (1 = OK, :data:`STATUS_CODES`), device-specific ``subcode``, names."""

    code: int
    subcode: int = 0
    error_name: str = ""
    text: str = ""
    TYPE = "STATUS"

    @property
    def code_name(self) -> str:
        return STATUS_CODES.get(self.code, f"CODE_{self.code}")

    def pack(self) -> bytes:
        if not 0 <= int(self.code) <= 0xFFFF:
            raise ValidationError(f"Expected a STATUS code in [0, 65535], got {self.code!r}")
        return (
            _STATUS_HEAD.pack(int(self.code), int(self.subcode), _fixed(self.error_name, 20, "an error name"))
            + self.text.encode("utf-8")
            + b"\0"
        )

    @classmethod
    def unpack(cls, content) -> Status:
        if len(content) < _STATUS_HEAD.size:
            raise MalformedBodyError(
                f"Expected a STATUS body of at least {_STATUS_HEAD.size} bytes, got {len(content)}"
            )
        code, sub, name = _STATUS_HEAD.unpack_from(content, 0)
        text = bytes(content[_STATUS_HEAD.size :]).split(b"\0", 1)[0]
        return cls(code, sub, _name(name), text.decode("utf-8", errors="replace"))


@dataclass(frozen=True)
class RawContent:
    """The undecoded content of a type trocar does not decode (kept only when asked: recording)."""

    data: bytes
    TYPE = ""

    def pack(self) -> bytes:
        return bytes(self.data)
