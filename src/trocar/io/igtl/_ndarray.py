"""NDARRAY bodies (OpenIGTLink specification, NDARRAY, protocol 2; ``igtl_ndarray.h``): an N-dimensional array.

Layout, big-endian::

    u8 scalar type | u8 dim | u16 size[dim] | data (row-major: the last index varies fastest)

Scalar types as IMAGE's (2 int8, 3 uint8, 4 int16, 5 uint16, 6 int32, 7 uint32, 10 float32, 11 float64) plus
13, complex (two float64, real then imaginary). The element count (the product of the sizes; one for
``dim`` 0, as in ``igtl_ndarray.c``) is checked against the bytes that arrived before the array is viewed (no
copy: the decoded array is a read-only view of the received body, in the wire's big-endian byte order).
The library's own ``igtl_ndarray_unpack`` does not check it ("TODO: check if the pack size is valid").
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from trocar.errors import ValidationError
from trocar.io.igtl._errors import MalformedBodyError

#: ``IGTL_NDARRAY_STYPE_TYPE_*`` -> numpy dtype (big-endian on the wire).
NDARRAY_TYPES = {
    2: np.dtype(np.int8),
    3: np.dtype(np.uint8),
    4: np.dtype(np.int16),
    5: np.dtype(np.uint16),
    6: np.dtype(np.int32),
    7: np.dtype(np.uint32),
    10: np.dtype(np.float32),
    11: np.dtype(np.float64),
    13: np.dtype(np.complex128),
}
_TYPE_OF = {dt: code for code, dt in NDARRAY_TYPES.items()}
_HEAD = struct.Struct(">BB")
MAX_NDARRAY_DIM = 255
MAX_NDARRAY_SIZE = 0xFFFF


@dataclass(frozen=True)
class NDArray:
    """An NDARRAY message: ``array`` of one of :data:`NDARRAY_TYPES` (either byte order), of at most 65535
    elements per dimension and at most 255 dimensions on the wire (numpy's own limit, 64, is lower: a body of more
    dimensions is refused). No unit travels with it: its meaning is the sender's convention (the CRTK joint
    state's: ``docs/openigtlink.md``)."""

    array: np.ndarray
    TYPE = "NDARRAY"

    @property
    def scalar_type(self) -> int:
        """The wire's scalar type code of ``array``."""
        return _TYPE_OF[np.asarray(self.array).dtype.newbyteorder("=")]

    def pack(self) -> bytes:
        a = np.asarray(self.array)
        dt = a.dtype.newbyteorder("=")
        if dt not in _TYPE_OF:
            raise ValidationError(
                f"Expected an NDARRAY of dtype in {sorted(str(t) for t in NDARRAY_TYPES.values())}, got {a.dtype}"
            )
        if a.ndim > MAX_NDARRAY_DIM or any(n > MAX_NDARRAY_SIZE for n in a.shape):
            raise ValidationError(
                f"Expected at most {MAX_NDARRAY_DIM} dimensions of at most {MAX_NDARRAY_SIZE} elements, got shape "
                f"{a.shape}"
            )
        head = _HEAD.pack(_TYPE_OF[dt], a.ndim) + struct.pack(f">{a.ndim}H", *a.shape)
        return head + np.ascontiguousarray(a, dtype=dt.newbyteorder(">")).tobytes()

    @classmethod
    def unpack(cls, content) -> NDArray:
        n_bytes = len(content)
        if n_bytes < _HEAD.size:
            raise MalformedBodyError(f"Expected an NDARRAY body of at least {_HEAD.size} bytes, got {n_bytes}")
        stype, dim = _HEAD.unpack_from(content, 0)
        if stype not in NDARRAY_TYPES:
            raise MalformedBodyError(f"Expected an NDARRAY scalar type in {sorted(NDARRAY_TYPES)}, got {stype}")
        head = _HEAD.size + 2 * dim
        if n_bytes < head:
            raise MalformedBodyError(
                f"Expected an NDARRAY of dim {dim} to hold {dim} u16 sizes ({head} bytes), got {n_bytes} bytes"
            )
        shape = struct.unpack_from(f">{dim}H", content, _HEAD.size)
        dt = NDARRAY_TYPES[stype].newbyteorder(">")
        need = math.prod(shape) * dt.itemsize  # Python integers: no overflow, nothing allocated
        if n_bytes - head != need:
            raise MalformedBodyError(
                f"Expected {need} data bytes for an NDARRAY of shape {shape} x {dt.itemsize} bytes, "
                f"got {n_bytes - head}"
            )
        a = np.frombuffer(content, dtype=dt, count=math.prod(shape), offset=head)
        try:
            a = a.reshape(shape)
        except ValueError:  # numpy holds at most 64 dimensions (32 before numpy 2); the wire up to 255
            raise MalformedBodyError(f"Expected an NDARRAY numpy can hold, got dim {dim} (numpy's limit)") from None
        a.flags.writeable = False
        return cls(a)
