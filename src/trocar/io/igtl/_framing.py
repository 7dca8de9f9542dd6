"""Framing of an OpenIGTLink byte stream (pure: bytes in, frames out; no socket, no clock).

TCP delivers a stream, not messages: a ``recv`` may hold half a header or twenty messages.
:class:`FrameParser` buffers what arrived and cuts it into whole frames (58-byte header + the body
size it announces). A header announcing more than ``max_body_bytes`` raises :class:`FramingError`
at once, before waiting for (or allocating) the body: the stream cannot be resynchronised after
that and the caller closes the connection. A header with an invalid field but a plausible size
is returned as a frame with its error, so the caller skips exactly that message.

A frame whose body is larger than ``direct_bytes`` (64 KiB by default) and has not arrived whole is
filled in place: its buffer is allocated once when its header is parsed, the rest of it is written
straight into that buffer (an anonymous memory map: pages are used as bytes arrive, so a header
announcing a large body reserves address space, not memory) (:meth:`FrameParser.receive_buffer` for
``recv_into``, or :meth:`feed`), and the body's CRC-64 is computed piece by piece as it arrives
(:attr:`Frame.body_crc`). So a 32 MiB message costs one copy of its bytes and no CRC pass at the end,
spread over as many reads as it takes (no quadratic buffer growth, no single long stall). With
``keep_bodies=False`` (a send-only server) such a body is checked and dropped piece by piece: the frame's
:attr:`Frame.raw` is then its header alone, and the parser holds at most one piece of it.

The buffer holds at most one partial frame plus the unparsed rest of the last chunk, so it is
bounded by ``HEADER_SIZE + max_body_bytes + chunk size``.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass

from trocar.io.igtl._codec import DEFAULT_MAX_BODY_BYTES
from trocar.io.igtl._crc import crc64
from trocar.io.igtl._errors import FramingError, HeaderError
from trocar.io.igtl._header import HEADER_SIZE, Header, unpack_header

_SIZE = struct.Struct(">Q")
_SIZE_OFFSET = 42  # u16 version + char[12] + char[20] + u32 + u32
DIRECT_BYTES = 65536


@dataclass(frozen=True)
class Frame:
    """One framed message: its raw bytes (header + body) and parsed header, or the header's error.

    ``raw`` is ``bytes``, or the anonymous :class:`mmap.mmap` it was received into for a body filled in
    place (larger than the parser's ``direct_bytes``; a buffer like bytes: ``len``, slicing, ``memoryview``,
    ``bytes(raw)``), or only the header (``bytearray``) when the parser does not keep such bodies.
    ``body_crc`` is the body's CRC-64 when the parser computed it as the body arrived (else None).
    """

    raw: bytes | bytearray | mmap.mmap
    header: Header | None
    error: HeaderError | None = None
    body_crc: int | None = None


class FrameParser:
    """Cut a byte stream into OpenIGTLink frames: :meth:`feed` bytes (or :meth:`receive_buffer` then
    :meth:`received`), then :meth:`next_frame` until None.

    Parameters
    ----------
    max_body_bytes : int
        Bound on an announced body size; beyond it :meth:`next_frame` raises :class:`FramingError`.
    direct_bytes : int
        A body larger than this that has not arrived whole is received in place, its CRC computed as it
        arrives (default 64 KiB).
    keep_bodies : bool
        ``False``: such a body is checked and dropped piece by piece (its frame's ``raw`` is the header).
    """

    def __init__(
        self,
        max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
        *,
        direct_bytes: int = DIRECT_BYTES,
        keep_bodies: bool = True,
    ):
        self.max_body_bytes = int(max_body_bytes)
        if not isinstance(direct_bytes, int) or direct_bytes < 0:
            raise ValueError(f"Expected direct_bytes an int >= 0 (bytes), got {direct_bytes!r}")
        self.direct_bytes = direct_bytes
        self.keep_bodies = bool(keep_bodies)
        self._buf = bytearray()
        self._pos = 0
        self._big: mmap.mmap | bytearray | None = None  # the frame being filled in place (header only if not kept)
        self._big_header: tuple[Header | None, HeaderError | None] = (None, None)
        self._size = self._left = 0  # body size and bytes of it still to come
        self._crc = 0
        self._scratch = bytearray()
        self._done: Frame | None = None

    @property
    def buffered(self) -> int:
        """Bytes received but not yet framed."""
        partial = 0 if self._big is None else HEADER_SIZE + self._size - self._left
        return len(self._buf) - self._pos + partial

    # ------------------------------------------------------------------ input
    def feed(self, data) -> None:
        """Append received bytes."""
        if self._big is not None:
            n = min(len(data), self._left)
            view = self.receive_buffer(n)
            view[:n] = memoryview(data)[:n]
            self.received(n)
            if n == len(data):
                return
            data = memoryview(data)[n:]
        if self._pos and (self._pos > 65536 or self._pos * 2 > len(self._buf)):
            del self._buf[: self._pos]
            self._pos = 0
        self._buf += data

    def receive_buffer(self, max_bytes: int) -> memoryview | None:
        """Where to ``recv_into`` the next bytes of a body being filled in place (at most ``max_bytes``,
        never past the body's end), then call :meth:`received`; None when no such body is pending (use
        :meth:`feed`)."""
        if self._big is None or self._done is not None:
            return None
        n = min(int(max_bytes), self._left)
        if self.keep_bodies:
            start = len(self._big) - self._left
            return memoryview(self._big)[start : start + n]
        if len(self._scratch) < n:
            self._scratch = bytearray(n)
        return memoryview(self._scratch)[:n]

    def received(self, n: int) -> None:
        """Account for ``n`` bytes written into the view of :meth:`receive_buffer`."""
        if n <= 0:
            return
        if self.keep_bodies:
            start = len(self._big) - self._left
            piece = memoryview(self._big)[start : start + n]
        else:
            piece = memoryview(self._scratch)[:n]
        self._crc = crc64(piece, self._crc)
        self._left -= n
        if self._left == 0:
            header, error = self._big_header
            self._done = Frame(self._big, header, error, self._crc)
            self._big = None

    # ------------------------------------------------------------------ output
    def has_frame(self) -> bool:
        """Whether :meth:`next_frame` has something to return (or raise) without more bytes."""
        if self._done is not None:
            return True
        if self._big is not None or len(self._buf) - self._pos < HEADER_SIZE:
            return False
        (size,) = _SIZE.unpack_from(self._buf, self._pos + _SIZE_OFFSET)
        return size > self.max_body_bytes or len(self._buf) - self._pos >= HEADER_SIZE + size

    def next_frame(self) -> Frame | None:
        """The next whole frame, or None until more bytes arrive; raises :class:`FramingError`."""
        if self._done is not None:
            frame, self._done = self._done, None
            return frame
        if self._big is not None:
            return None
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
            if size > self.direct_bytes:
                self._fill_in_place(size, avail)
            return None
        raw = bytes(self._buf[self._pos : self._pos + end])
        self._pos += end
        try:
            return Frame(raw, unpack_header(raw))
        except HeaderError as exc:
            return Frame(raw, None, exc)

    def _fill_in_place(self, size: int, avail: int) -> None:
        """Move a large frame's first ``avail`` bytes (all that is buffered) into its own buffer."""
        head = bytes(self._buf[self._pos : self._pos + HEADER_SIZE])
        try:
            self._big_header = (unpack_header(head), None)
        except HeaderError as exc:
            self._big_header = (None, exc)
        # an anonymous map, not bytearray(n): its pages are reserved, not touched (bytearray zeroes them), so a
        # header announcing 64 MiB costs the memory of what actually arrives, not of what it announces
        self._big = mmap.mmap(-1, HEADER_SIZE + size) if self.keep_bodies else bytearray(head)
        self._big[:HEADER_SIZE] = head
        self._size = self._left = size
        self._crc = 0
        got = bytes(self._buf[self._pos + HEADER_SIZE : self._pos + avail])
        del self._buf[:]
        self._pos = 0
        if got:
            self.feed(got)
