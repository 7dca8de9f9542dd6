"""IMAGE bodies (OpenIGTLink specification, IMAGE, image header version 1).

Layout, big-endian::

    u16 version = 1 | u8 components | u8 scalar type | u8 endian (1 big, 2 little) | u8 frame (1 RAS, 2 LPS)
    | u16 size[3] (i, j, k) | f32 t[3] s[3] n[3] (axis direction x spacing, mm) | f32 c[3] (image centre, mm)
    | u16 subvolume offset[3] | u16 subvolume size[3] | pixels (k, j, i, components) of the subvolume

The pixel count is checked against the bytes that arrived before the array is viewed (no copy: the
decoded pixels are a read-only view of the received body).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_array
from trocar.errors import ValidationError
from trocar.io.igtl._errors import MalformedBodyError

SCALAR_TYPES = {
    2: np.int8,
    3: np.uint8,
    4: np.int16,
    5: np.uint16,
    6: np.int32,
    7: np.uint32,
    10: np.float32,
    11: np.float64,
}
_TYPE_OF = {np.dtype(v): k for k, v in SCALAR_TYPES.items()}
_HEAD = struct.Struct(">HBBBB3H12f6H")


@dataclass(frozen=True)
class Image:
    """An image or volume.

    pixels : ndarray, shape (k, j, i, components) (a 2-D array is one slice with one component)
    ijk_to_world : ndarray (4, 4), mm; column 3 is the centre of voxel (0, 0, 0) (pyigtl's convention);
        the wire carries the image centre instead, converted both ways here.
    coordinate_system : "RAS" or "LPS"
    size_ijk : the full image size when ``pixels`` is a subvolume starting at ``subvolume_offset``.
    """

    pixels: np.ndarray
    ijk_to_world: np.ndarray
    coordinate_system: str = "RAS"
    size_ijk: tuple[int, int, int] | None = None
    subvolume_offset: tuple[int, int, int] = (0, 0, 0)
    TYPE = "IMAGE"

    @classmethod
    def from_array(cls, pixels, ijk_to_world=None, coordinate_system: str = "RAS") -> Image:
        """From (rows, cols) grey, (rows, cols, components) colour, or (k, j, i, components) volume arrays."""
        a = np.asarray(pixels)
        if a.ndim == 2:
            a = a[None, :, :, None]
        elif a.ndim == 3:
            a = a[None]
        elif a.ndim != 4:
            raise ValidationError(f"Expected pixels of 2, 3 or 4 dimensions, got shape {a.shape}")
        return cls(
            a,
            np.eye(4) if ijk_to_world is None else check_array(ijk_to_world, "ijk_to_world", (4, 4)),
            coordinate_system,
        )

    def pack(self) -> bytes:
        a = np.asarray(self.pixels)
        if a.ndim != 4:
            raise ValidationError(f"Expected pixels of shape (k, j, i, components), got {a.shape}")
        if a.dtype.newbyteorder("=") not in _TYPE_OF:
            raise ValidationError(
                f"Expected pixels of dtype in {sorted(str(np.dtype(t)) for t in SCALAR_TYPES.values())}, got {a.dtype}"
            )
        if self.coordinate_system not in ("RAS", "LPS"):
            raise ValidationError(f"Expected coordinate_system 'RAS' or 'LPS', got {self.coordinate_system!r}")
        k, j, i, comps = a.shape
        if max(k, j, i) > 0xFFFF or not 1 <= comps <= 255:
            raise ValidationError(f"Expected at most 65535 voxels per axis and 1-255 components, got shape {a.shape}")
        size = self.size_ijk or (i, j, k)
        M = check_array(self.ijk_to_world, "ijk_to_world", (4, 4))
        centre = M @ np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0, (size[2] - 1) / 2.0, 1.0])
        big = a.dtype.byteorder == ">" or (a.dtype.byteorder == "=" and np.little_endian is False)
        head = _HEAD.pack(
            1,
            comps,
            _TYPE_OF[a.dtype.newbyteorder("=")],
            1 if big else 2,
            1 if self.coordinate_system == "RAS" else 2,
            *size,
            *M[:3, 0],
            *M[:3, 1],
            *M[:3, 2],
            *centre[:3],
            *self.subvolume_offset,
            i,
            j,
            k,
        )
        return head + np.ascontiguousarray(a).tobytes()

    @classmethod
    def unpack(cls, content) -> Image:
        if len(content) < _HEAD.size:
            raise MalformedBodyError(f"Expected an IMAGE body of at least {_HEAD.size} bytes, got {len(content)}")
        v = _HEAD.unpack_from(content, 0)
        version, comps, stype, endian, frame = v[:5]
        size = tuple(v[5:8])
        f = np.array(v[8:20], dtype=np.float64)
        off, sub = tuple(v[20:23]), tuple(v[23:26])
        if stype not in SCALAR_TYPES or endian not in (1, 2) or frame not in (1, 2) or comps < 1:
            raise MalformedBodyError(
                f"Expected IMAGE scalar type in {sorted(SCALAR_TYPES)}, endian 1|2, frame 1|2, components >= 1, "
                f"got {stype}, {endian}, {frame}, {comps}"
            )
        if not np.all(np.isfinite(f)):
            raise MalformedBodyError("Expected a finite IMAGE matrix")
        if any(o + s > n for o, s, n in zip(off, sub, size)):
            raise MalformedBodyError(f"Expected the subvolume {off} + {sub} inside the image {size}")
        dt = np.dtype(SCALAR_TYPES[stype]).newbyteorder(">" if endian == 1 else "<")
        need = sub[0] * sub[1] * sub[2] * comps * dt.itemsize
        if len(content) - _HEAD.size != need:
            raise MalformedBodyError(
                f"Expected {need} pixel bytes for {sub} x {comps} x {dt.itemsize}, got {len(content) - _HEAD.size}"
            )
        pixels = np.frombuffer(content, dtype=dt, offset=_HEAD.size).reshape(sub[2], sub[1], sub[0], comps)
        M = np.eye(4)
        M[:3, 0], M[:3, 1], M[:3, 2] = f[0:3], f[3:6], f[6:9]
        M[:3, 3] = f[9:12] - M[:3, :3] @ np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0, (size[2] - 1) / 2.0])
        return cls(pixels, M, "RAS" if frame == 1 else "LPS", size, off)
