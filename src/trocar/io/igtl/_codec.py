"""Whole OpenIGTLink messages: :class:`Message`, :func:`encode` and :func:`decode` (pure; no I/O).

:func:`decode` checks, in this order: the header (:class:`HeaderError`), the body size against
``max_body_bytes`` before any allocation (:class:`FramingError`: a 4 GiB body is refused, not
awaited), the CRC-64 (:class:`CrcError`), the type (:class:`UnknownTypeError`), the version-2
extended header and metadata, then the type's own layout (:class:`MalformedBodyError`,
:class:`NonRigidTransformError`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from trocar.errors import ValidationError
from trocar.io.igtl._content import DEFAULT_RIGID_ATOL, Points, Position, RawContent, Status, String, Transform
from trocar.io.igtl._crc import crc64
from trocar.io.igtl._errors import CrcError, FramingError, HeaderError, UnknownTypeError
from trocar.io.igtl._header import (
    EXTENDED_HEADER_SIZE,
    HEADER_SIZE,
    Header,
    pack_header,
    pack_metadata,
    split_v2_body,
    unpack_header,
)
from trocar.io.igtl._image import Image
from trocar.io.igtl._ndarray import NDArray
from trocar.io.igtl._polydata import PolyData
from trocar.io.igtl._sensor import Sensor

#: Default bound on a body: 64 MiB (a 2048 x 2048 x 4-component float32 image; assumption).
DEFAULT_MAX_BODY_BYTES = 64 * 1024 * 1024
CONTENT_TYPES = {c.TYPE: c for c in (Transform, Position, Points, PolyData, String, Status, Image, Sensor, NDArray)}
_EXT = struct.Struct(">HHII")


@dataclass(frozen=True)
class Message:
    """One OpenIGTLink message.

    device_name : str (at most 20 bytes), e.g. ``"NeedleToTracker"``
    content : Transform | Position | Points | PolyData | String | Status | Image | Sensor | NDArray (| RawContent)
    timestamp_s : sender's clock, s since 1970 (0: none)
    metadata : key/value strings (header version 2 only)
    header_version : 1 (protocols 1, 2) or 2 (protocol 3: extended header and metadata)
    """

    device_name: str
    content: Any
    timestamp_s: float = 0.0
    metadata: dict[str, str] = field(default_factory=dict)
    header_version: int = 1
    message_id: int = 0
    type_name: str = ""

    @property
    def type(self) -> str:
        return self.type_name or self.content.TYPE


def encode(message: Message) -> bytes:
    """The wire bytes of ``message`` (header + body; metadata only with header version 2)."""
    if message.header_version not in (1, 2):
        raise ValidationError(f"Expected header_version 1 or 2, got {message.header_version!r}")
    if message.metadata and message.header_version == 1:
        raise ValidationError("Expected header_version 2 to send metadata (header version 1 has none)")
    content = message.content.pack()
    if message.header_version == 2:
        mh, mb = pack_metadata(message.metadata)
        body = (
            _EXT.pack(EXTENDED_HEADER_SIZE, len(mh), len(mb), int(message.message_id) & 0xFFFFFFFF) + content + mh + mb
        )
    else:
        body = content
    return (
        pack_header(message.header_version, message.type, message.device_name, message.timestamp_s, body, crc64(body))
        + body
    )


def check_body_size(header: Header, max_body_bytes: int) -> None:
    """Refuse a body larger than the bound (before reading or allocating it)."""
    if header.body_size > max_body_bytes:
        raise FramingError(
            f"Expected a body of at most {max_body_bytes} bytes, got a header announcing {header.body_size} bytes "
            f"({header.type_name} {header.device_name!r})"
        )


def decode_body(
    header: Header,
    body,
    *,
    rigid_atol: float | None = DEFAULT_RIGID_ATOL,
    allow_unknown: bool = False,
    check_crc: bool = True,
) -> Message:
    """Decode ``body`` (exactly ``header.body_size`` bytes) of a parsed header."""
    if len(body) != header.body_size:
        raise HeaderError(f"Expected a {header.body_size}-byte body, got {len(body)} bytes")
    if check_crc:
        crc = crc64(body)
        if crc != header.crc:
            raise CrcError(
                f"Expected CRC-64 {header.crc:#018x} of the {header.type_name} {header.device_name!r} body, "
                f"computed {crc:#018x}"
            )
    cls = CONTENT_TYPES.get(header.type_name)
    if cls is None and not allow_unknown:
        raise UnknownTypeError(f"Expected a message type in {sorted(CONTENT_TYPES)}, got {header.type_name!r}")
    metadata: dict[str, str] = {}
    message_id = 0
    content = memoryview(body)
    if header.version == 2:
        content, metadata, message_id = split_v2_body(body)
    if cls is None:
        value: Any = RawContent(bytes(content))
    elif cls is Transform:
        value = Transform.unpack(content, rigid_atol)
    else:
        value = cls.unpack(content)
    return Message(
        header.device_name, value, header.timestamp_s, metadata, header.version, message_id, header.type_name
    )


def decode(
    data,
    *,
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
    rigid_atol: float | None = DEFAULT_RIGID_ATOL,
    allow_unknown: bool = False,
) -> Message:
    """Decode exactly one whole message (header + body) from ``data``."""
    header = unpack_header(data)
    check_body_size(header, max_body_bytes)
    if len(data) != HEADER_SIZE + header.body_size:
        raise HeaderError(f"Expected {HEADER_SIZE} + {header.body_size} bytes, got {len(data)}")
    return decode_body(header, memoryview(data)[HEADER_SIZE:], rigid_atol=rigid_atol, allow_unknown=allow_unknown)
