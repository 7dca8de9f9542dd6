"""The OpenIGTLink header (58 bytes, header versions 1 and 2) and the version-2 extended header
and metadata (OpenIGTLink specification, "Header" and "Extended Header / Metadata", protocol 3).

Header, big-endian::

    u16 version | char[12] type | char[20] device name | u32 seconds | u32 fraction | u64 body size | u64 CRC-64

The timestamp is seconds since 1970 plus ``fraction / 2^32`` s. With header version 2 the body is::

    extended header (u16 size = 12, u16 metadata header size, u32 metadata size, u32 message id)
    | content | metadata header (u16 count, count x (u16 key size, u16 value encoding, u32 value size))
    | metadata (keys and values)

Every size is checked against what the body holds before anything is sliced.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from trocar.errors import ValidationError
from trocar.io.igtl._errors import HeaderError, MalformedBodyError

HEADER_SIZE = 58
EXTENDED_HEADER_SIZE = 12
ENCODING_ASCII = 3  # IANA MIBenum US-ASCII
ENCODING_UTF8 = 106  # IANA MIBenum UTF-8
_HEADER = struct.Struct(">H12s20sIIQQ")
_EXT = struct.Struct(">HHII")
_META_ENTRY = struct.Struct(">HHI")
_TWO32 = 4294967296.0


class Header(NamedTuple):
    """A decoded header: ``timestamp_s`` is the sender's clock (s since 1970, 0 = none)."""

    version: int
    type_name: str
    device_name: str
    timestamp_s: float
    body_size: int
    crc: int


def timestamp_to_wire(timestamp_s: float) -> tuple[int, int]:
    """``(seconds, fraction)`` with ``fraction = round(frac * 2^32)`` (clamped to 2^32 - 1)."""
    t = float(timestamp_s)
    if not math.isfinite(t) or t < 0 or t >= _TWO32:
        raise ValidationError(f"Expected timestamp_s in [0, 2^32) s, got {timestamp_s!r}")
    sec = int(t)
    frac = min(int(round((t - sec) * _TWO32)), 0xFFFFFFFF)
    return sec, frac


def timestamp_from_wire(sec: int, frac: int) -> float:
    return sec + frac / _TWO32


def _fixed(text: str, size: int, what: str) -> bytes:
    raw = text.encode("ascii") if what == "type" else text.encode("utf-8")
    if len(raw) > size:
        raise ValidationError(f"Expected the {what} name to be at most {size} bytes, got {text!r} ({len(raw)} bytes)")
    return raw


def pack_header(version: int, type_name: str, device_name: str, timestamp_s: float, body: bytes, crc: int) -> bytes:
    """The 58-byte header of ``body`` (whose CRC-64 is ``crc``)."""
    if version not in (1, 2):
        raise ValidationError(f"Expected header version 1 or 2, got {version!r}")
    sec, frac = timestamp_to_wire(timestamp_s)
    return _HEADER.pack(
        version, _fixed(type_name, 12, "type"), _fixed(device_name, 20, "device"), sec, frac, len(body), crc
    )


def _text(raw: bytes, what: str) -> str:
    raw = raw.split(b"\0", 1)[0]
    try:
        return raw.decode("ascii" if what == "type" else "utf-8")
    except UnicodeDecodeError:
        raise HeaderError(f"Expected an {'ASCII' if what == 'type' else 'UTF-8'} {what} name, got {raw!r}") from None


def unpack_header(data) -> Header:
    """Decode the first 58 bytes of ``data``; raises :class:`HeaderError` (truncated, bad version or names)."""
    if len(data) < HEADER_SIZE:
        raise HeaderError(f"Expected a {HEADER_SIZE}-byte header, got {len(data)} bytes")
    version, type_raw, dev_raw, sec, frac, body_size, crc = _HEADER.unpack_from(data, 0)
    if version not in (1, 2):
        raise HeaderError(f"Expected header version 1 or 2, got {version}")
    type_name = _text(type_raw, "type")
    if not type_name:
        raise HeaderError("Expected a message type name, got an empty one")
    return Header(version, type_name, _text(dev_raw, "device"), timestamp_from_wire(sec, frac), body_size, crc)


def pack_metadata(metadata: dict[str, str]) -> tuple[bytes, bytes]:
    """``(metadata header, metadata)`` of a key/value map (keys UTF-8; values ASCII when possible, else UTF-8)."""
    if len(metadata) > 0xFFFF:
        raise ValidationError(f"Expected at most 65535 metadata entries, got {len(metadata)}")
    head = [struct.pack(">H", len(metadata))]
    body = []
    for key, value in metadata.items():
        k = str(key).encode("utf-8")
        v = str(value)
        enc = ENCODING_ASCII if v.isascii() else ENCODING_UTF8
        vb = v.encode("ascii" if enc == ENCODING_ASCII else "utf-8")
        if len(k) > 0xFFFF:
            raise ValidationError(f"Expected a metadata key of at most 65535 bytes, got {len(k)} bytes")
        head.append(_META_ENTRY.pack(len(k), enc, len(vb)))
        body += [k, vb]
    return b"".join(head), b"".join(body)


def _decode_text(raw: bytes, encoding: int, what: str) -> str:
    if encoding not in (ENCODING_ASCII, ENCODING_UTF8):
        raise MalformedBodyError(f"Expected {what} encoding 3 (US-ASCII) or 106 (UTF-8), got {encoding}")
    try:
        return raw.decode("ascii" if encoding == ENCODING_ASCII else "utf-8")
    except UnicodeDecodeError:
        raise MalformedBodyError(
            f"Expected {what} to be valid {'ASCII' if encoding == ENCODING_ASCII else 'UTF-8'}, got {raw[:40]!r}"
        ) from None


def split_v2_body(body) -> tuple[memoryview, dict[str, str], int]:
    """``(content, metadata, message id)`` of a header-version-2 body; :class:`MalformedBodyError` if inconsistent."""
    body = memoryview(body)
    n = len(body)
    if n < EXTENDED_HEADER_SIZE:
        raise MalformedBodyError(f"Expected a {EXTENDED_HEADER_SIZE}-byte extended header, got a {n}-byte body")
    ext_size, meta_head_size, meta_size, message_id = _EXT.unpack_from(body, 0)
    if ext_size < EXTENDED_HEADER_SIZE or ext_size + meta_head_size + meta_size > n:
        raise MalformedBodyError(
            f"Expected extended header ({ext_size}) + metadata header ({meta_head_size}) + metadata ({meta_size}) "
            f"<= body size {n} with extended header >= {EXTENDED_HEADER_SIZE}"
        )
    content_end = n - meta_head_size - meta_size
    metadata: dict[str, str] = {}
    if meta_head_size:
        head = body[content_end : content_end + meta_head_size]
        if meta_head_size < 2:
            raise MalformedBodyError(f"Expected a metadata header of at least 2 bytes, got {meta_head_size}")
        (count,) = struct.unpack_from(">H", head, 0)
        if 2 + 8 * count != meta_head_size:
            raise MalformedBodyError(
                f"Expected metadata header size 2 + 8 x {count} = {2 + 8 * count}, got {meta_head_size}"
            )
        pos = content_end + meta_head_size
        end = n
        for i in range(count):
            key_size, enc, value_size = _META_ENTRY.unpack_from(head, 2 + 8 * i)
            if pos + key_size + value_size > end:
                raise MalformedBodyError(
                    f"Expected metadata entry {i} ({key_size} + {value_size} bytes) within the "
                    f"{meta_size}-byte metadata"
                )
            key = _decode_text(bytes(body[pos : pos + key_size]), ENCODING_UTF8, "metadata key")
            pos += key_size
            metadata[key] = _decode_text(bytes(body[pos : pos + value_size]), enc, f"metadata value of {key!r}")
            pos += value_size
    elif meta_size:
        raise MalformedBodyError(f"Expected no metadata without a metadata header, got {meta_size} bytes")
    return body[ext_size:content_end], metadata, message_id
