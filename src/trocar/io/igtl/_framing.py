"""Framing of an OpenIGTLink byte stream (pure: bytes in, frames out; no socket, no clock).

TCP delivers a stream, not messages: a ``recv`` may hold half a header or twenty messages.
:class:`FrameParser` buffers what arrived and cuts it into whole frames (58-byte header + the body
size it announces). A header announcing more than ``max_body_bytes`` raises :class:`FramingError`
at once, before waiting for (or allocating) the body: the stream cannot be resynchronised after
that and the caller closes the connection. A header with an invalid field but a plausible size
is returned as a frame with its error, so the caller skips exactly that message.

The buffer holds at most one partial frame plus the unparsed rest of the last chunk, so it is
bounded by ``HEADER_SIZE + max_body_bytes + chunk size``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from trocar.io.igtl._codec import DEFAULT_MAX_BODY_BYTES
from trocar.io.igtl._errors import FramingError, HeaderError
from trocar.io.igtl._header import HEADER_SIZE, Header, unpack_header

__all__ = ["Frame", "FrameParser"]

_SIZE = struct.Struct(">Q")
_SIZE_OFFSET = 42  # u16 version + char[12] + char[20] + u32 + u32


@dataclass(frozen=True)
class Frame:
    """One framed message: its raw bytes (header + body) and parsed header, or the header's error."""

    raw: bytes
    header: Header | None
    error: HeaderError | None = None


class FrameParser:
    """Cut a byte stream into OpenIGTLink frames: :meth:`feed` bytes, then :meth:`next_frame` until None."""

    def __init__(self, max_body_bytes: int = DEFAULT_MAX_BODY_BYTES):
        self.max_body_bytes = int(max_body_bytes)
        self._buf = bytearray()
        self._pos = 0

    @property
    def buffered(self) -> int:
        """Bytes received but not yet framed."""
        return len(self._buf) - self._pos

    def feed(self, data) -> None:
        if self._pos and (self._pos > 65536 or self._pos * 2 > len(self._buf)):
            del self._buf[: self._pos]
            self._pos = 0
        self._buf += data

    def next_frame(self) -> Frame | None:
        """The next whole frame, or None until more bytes arrive; raises :class:`FramingError`."""
        avail = len(self._buf) - self._pos
        if avail < HEADER_SIZE:
            return None
        (size,) = _SIZE.unpack_from(self._buf, self._pos + _SIZE_OFFSET)
        if size > self.max_body_bytes:
            type_raw = bytes(self._buf[self._pos + 2 : self._pos + 14]).split(b"\0", 1)[0]
            raise FramingError(
                f"Expected a body of at most {self.max_body_bytes} bytes, got a header announcing {size} bytes "
                f"(type {type_raw!r})"
            )
        end = HEADER_SIZE + size
        if avail < end:
            return None
        raw = bytes(self._buf[self._pos : self._pos + end])
        self._pos += end
        try:
            return Frame(raw, unpack_header(raw))
        except HeaderError as exc:
            return Frame(raw, None, exc)
