"""SENSOR bodies (OpenIGTLink specification, SENSOR, protocol 2; ``igtl_sensor.h``): an array of float64 readings
in one unit.

Layout, big-endian::

    u8 larray (0-255) | u8 status (reserved) | u64 unit (igtl_unit.h, :class:`~trocar.io.igtl.Unit`)
    | f64 data[larray]

One unit covers the whole array, so a vector of mixed units (a wrench: N and N*m) travels with no unit (code 0)
and a stated order (``docs/openigtlink.md``, "CRTK over OpenIGTLink").
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from trocar._validation import check_array
from trocar.errors import ValidationError
from trocar.io.igtl._errors import MalformedBodyError
from trocar.io.igtl._unit import Unit

_HEAD = struct.Struct(">BBQ")
#: Most values a SENSOR holds (``larray`` is a u8).
MAX_SENSOR_VALUES = 255


@dataclass(frozen=True)
class Sensor:
    """A SENSOR message: ``values`` (float64, at most 255, finite) in ``unit``; ``status`` is reserved (0-255).

    Decoded values are a read-only float64 array; a non-finite reading is refused both ways (a sender with nothing
    to report sends no message, or a flag of its own convention).
    """

    values: np.ndarray
    unit: Unit = field(default_factory=Unit)
    status: int = 0
    TYPE = "SENSOR"

    def pack(self) -> bytes:
        v = check_array(self.values, "values", (None,))
        if v.size > MAX_SENSOR_VALUES:
            raise ValidationError(f"Expected at most {MAX_SENSOR_VALUES} SENSOR values (larray is a u8), got {v.size}")
        if not isinstance(self.unit, Unit):
            raise ValidationError(f"Expected unit a trocar.io.igtl.Unit (e.g. Unit.parse('N*m')), got {self.unit!r}")
        if not isinstance(self.status, int) or not 0 <= self.status <= 255:
            raise ValidationError(f"Expected a SENSOR status in [0, 255], got {self.status!r}")
        return _HEAD.pack(v.size, self.status, self.unit.code) + v.astype(">f8").tobytes()

    @classmethod
    def unpack(cls, content) -> Sensor:
        n_bytes = len(content)
        if n_bytes < _HEAD.size:
            raise MalformedBodyError(
                f"Expected a SENSOR body of at least {_HEAD.size} bytes (larray, status, unit), got {n_bytes}"
            )
        n, status, code = _HEAD.unpack_from(content, 0)
        if n_bytes != _HEAD.size + 8 * n:
            raise MalformedBodyError(
                f"Expected a SENSOR of larray {n} float64 values in {_HEAD.size + 8 * n} bytes, got {n_bytes} bytes"
            )
        unit = Unit.from_code(code)
        v = np.frombuffer(content, dtype=">f8", count=n, offset=_HEAD.size).astype(np.float64)
        finite = all(map(math.isfinite, v.tolist())) if n <= 16 else bool(np.isfinite(v).all())  # small: no ufunc
        if not finite:
            raise MalformedBodyError(f"Expected finite SENSOR values, got {v.tolist()}")
        v.flags.writeable = False
        return cls(v, unit, status)
