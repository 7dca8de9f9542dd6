"""Record OpenIGTLink streams into MCAP, read them back, pace a replay, and summarise a live stream.

``recording.mcap``: one channel per (device name, message type), topic = the device name, message
encoding ``openigtlink`` (the raw message bytes, header and body, exactly as received; no schema),
channel metadata ``{"type": ...}``. Each message's ``log_time`` is its receive time (ns since 1970:
the monotonic receive time shifted by the wall-clock offset taken once when the recorder opened, so
intervals are those of the monotonic clock), ``publish_time`` the sender's header timestamp (ns).
Readers that do not know OpenIGTLink still list devices, counts and times (Foxglove, ``mcap info``).

Crash safety: the recorder closes its chunk and hands the file's bytes to the OS at least every
``flush_interval_s`` (0.5 s; mcap's ``Writer.flush``), so a killed recorder loses at most that much; its file
then has no summary and no footer. :func:`open_recording` reads such a cut file record by record up to its last
complete chunk (``complete`` false, with the reason), and :func:`repair_recording` rewrites it as a complete file,
keeping the cut original as ``recording.cut.mcap``.
"""

from __future__ import annotations

import collections
import os
import time
from dataclasses import dataclass
from pathlib import Path

from trocar._optional import available, require
from trocar._validation import check_positive
from trocar.errors import MissingExtraError, ValidationError
from trocar.io.igtl._header import Header

RECORDING_NAME = "recording.mcap"
CUT_NAME = "recording.cut.mcap"
MESSAGE_ENCODING = "openigtlink"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def require_mcap(purpose: str, module: str = "mcap"):
    """Import ``module`` of the mcap package, or raise one line naming the ``igtl`` extra (which holds it)."""
    if not available("mcap"):
        raise MissingExtraError(f"mcap is not installed for {purpose}: pip install 'trocar[igtl]'", extra="igtl")
    return require(module, purpose)


class McapRecorder:
    """Write every received OpenIGTLink frame to an MCAP file (use as the endpoint's ``on_frame`` tap).

    Parameters
    ----------
    path : path-like
        The ``.mcap`` file (overwritten).
    flush_interval_s : float
        Longest time, in (0, 1] s, a received message waits before its chunk is closed and written to the OS
        (checked at each message and at each :meth:`tick`); a SIGKILL loses at most this much of the stream.
    """

    def __init__(self, path, *, flush_interval_s: float = 0.5):
        mcap_writer = require_mcap("recording OpenIGTLink to MCAP", "mcap.writer")
        if not 0 < flush_interval_s <= 1.0:
            raise ValidationError(f"Expected flush_interval_s in (0, 1] s, got {flush_interval_s!r}")
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self._f = open(self.path, "wb")
        self._w = mcap_writer.Writer(self._f)
        self._w.start(profile="", library="trocar.io.igtl")
        self._w.flush()  # the header reaches the file at once: a recorder killed now leaves a readable, empty file
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: collections.Counter = collections.Counter()
        self._epoch_minus_mono_ns = time.time_ns() - time.monotonic_ns()
        self._pending_since_ns: int | None = None  # monotonic time of the oldest message not yet written
        self.counts: collections.Counter = collections.Counter()
        self.chunks = 0
        self.closed = False

    def __call__(self, raw: bytes, header: Header, rx_ns: int, peer: str) -> None:
        key = (header.device_name, header.type_name)
        ch = self._channels.get(key)
        if ch is None:
            ch = self._w.register_channel(
                header.device_name, MESSAGE_ENCODING, 0, {"type": header.type_name, "peer": peer}
            )
            self._channels[key] = ch
        self._seq[ch] += 1
        self._w.add_message(
            ch, rx_ns + self._epoch_minus_mono_ns, bytes(raw), int(header.timestamp_s * 1e9), self._seq[ch]
        )
        self.counts[f"{header.device_name} {header.type_name}"] += 1
        if self._pending_since_ns is None:
            self._pending_since_ns = time.monotonic_ns()
        self.tick()

    def tick(self) -> None:
        """Close the chunk and write it out if its oldest message has waited ``flush_interval_s`` (call it from
        the receive loop, so a stream that goes quiet is written out too)."""
        since = self._pending_since_ns
        if since is not None and time.monotonic_ns() - since >= self.flush_interval_s * 1e9:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress (if any) and hand every byte written so far to the OS."""
        if not self.closed and self._pending_since_ns is not None:
            self._w.flush()
            self._pending_since_ns = None
            self.chunks += 1

    def close(self) -> None:
        if not self.closed:
            self._w.finish()
            self._f.close()
            self.closed = True


@dataclass(frozen=True)
class RecordedMessage:
    log_time_ns: int
    device: str
    type_name: str
    raw: bytes


@dataclass(frozen=True)
class Recording:
    """What :func:`open_recording` read: the messages in log-time order, whether the file was complete (its
    footer and closing magic there), and why reading stopped when it was not."""

    path: Path
    messages: list
    complete: bool
    cut_reason: str = ""

    @property
    def span_s(self) -> float:
        m = self.messages
        return (m[-1].log_time_ns - m[0].log_time_ns) * 1e-9 if m else 0.0

    def describe_cut(self) -> str:
        """One line: the file was cut, how many messages over how many seconds could be read."""
        return (
            f"{self.path} was cut ({self.cut_reason}): {len(self.messages)} messages over {self.span_s:.1f} s "
            "read up to its last complete chunk"
        )


def _recording_path(path) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / RECORDING_NAME
    if not p.is_file():
        raise ValidationError(
            f"Expected a run directory holding {RECORDING_NAME} (from 'trocar igtl record'), got {str(path)!r}"
        )
    return p


def _check_start(p: Path) -> tuple[int, bytes]:
    """The file's size and last 8 bytes; a file that cannot be an MCAP recording raises one line saying why."""
    size = p.stat().st_size
    if size == 0:
        raise ValidationError(
            f"Expected a readable MCAP file at {str(p)!r}, got: it is empty (0 bytes): "
            "the recorder was killed before its first chunk"
        )
    with open(p, "rb") as f:
        head = f.read(8)
        f.seek(max(0, size - 8))
        tail = f.read(8)
    if head != MCAP_MAGIC[: len(head)] or len(head) < 8:
        raise ValidationError(
            f"Expected a readable MCAP file at {str(p)!r}, got: {size} bytes not starting with the MCAP magic "
            f"(first bytes {head!r}): not an MCAP file"
        )
    return size, tail


def open_recording(path) -> Recording:
    """Every message of a recording (a run directory or the ``.mcap`` file), in log-time order, also from a file
    cut by a killed recorder (read record by record up to its last complete chunk; ``complete`` false).

    Raises
    ------
    ValidationError
        No such file, an empty file, a file that is not MCAP, or one whose records are damaged before the end.
    """
    mcap_reader = require_mcap("reading OpenIGTLink recordings", "mcap.reader")
    p = _recording_path(path)
    size, tail = _check_start(p)
    if tail == MCAP_MAGIC and size > 16:
        try:
            with open(p, "rb") as f:
                reader = mcap_reader.make_reader(f)
                out = [_message(ch, msg) for _, ch, msg in reader.iter_messages(log_time_order=True)]
            return Recording(p, [m for m in out if m is not None], True)
        except Exception as exc:  # the mcap package raises its own exception types for a damaged file
            if isinstance(exc, (ValidationError, MemoryError)):
                raise
            ended = f"its index is damaged ({type(exc).__name__}: {exc})"
    else:
        ended = "no footer: its recorder was killed or its disk filled"
    out, reason = _read_sequential(p)
    out.sort(key=lambda m: m.log_time_ns)
    return Recording(p, out, False, ended if not reason else f"{ended}; {reason}")


def _message(channel, msg) -> RecordedMessage | None:
    if channel.message_encoding != MESSAGE_ENCODING:
        return None
    return RecordedMessage(msg.log_time, channel.topic, channel.metadata.get("type", ""), bytes(msg.data))


def _read_sequential(p: Path) -> tuple[list[RecordedMessage], str]:
    """The messages of the complete records of ``p``, in file order, and what stopped the reading."""
    pairs, reason = _records_sequential(p)
    out = [m for m in (_message(ch, msg) for ch, msg in pairs) if m is not None]
    return out, reason


def _records_sequential(p: Path) -> tuple[list, str]:
    """``(channel, message)`` records of ``p`` read one after the other up to the first incomplete or damaged
    one (a chunk cut by a kill), and what stopped the reading (``""``: the end)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    pairs: list = []
    channels: dict[int, object] = {}
    reason = ""
    with open(p, "rb") as f:
        good = 0  # where the last record read whole ends
        try:
            for record in StreamReader(f, record_size_limit=1 << 31).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    pairs.append((channels[record.channel_id], record))
                good = f.tell()
        except MemoryError:
            raise
        except Exception:  # EndOfFile, a chunk cut short (zstd, struct): the end of what was written
            size = p.stat().st_size
            cut = size - good
            reason = f"{cut} bytes of a cut record after byte {good} ignored" if cut > 0 else "ends after a whole chunk"
    return pairs, reason


def repair_recording(path) -> tuple[Path, Path, int]:
    """Rewrite a cut recording (a run directory or the ``.mcap`` file) as a complete MCAP file with every message
    that could be read; the cut original is kept beside it as ``recording.cut.mcap`` (``recording.cut-2.mcap``,
    ... if that exists). Returns ``(repaired file, kept original, messages)``.

    Raises
    ------
    ValidationError
        The file is complete already (nothing to repair), not MCAP, or holds no complete message.
    """
    mcap_writer = require_mcap("repairing OpenIGTLink recordings", "mcap.writer")
    got = open_recording(path)
    p = got.path
    if got.complete:
        raise ValidationError(f"Expected a cut recording to repair, got the complete file {str(p)!r}: nothing to do")
    pairs, _ = _records_sequential(p)
    if not pairs:
        raise ValidationError(
            f"Expected at least one complete message in {str(p)!r}, got none ({got.cut_reason}): nothing to repair"
        )
    pairs.sort(key=lambda cm: cm[1].log_time)
    tmp = p.with_name(p.name + f".tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        w = mcap_writer.Writer(f)
        w.start(profile="", library="trocar.io.igtl (repaired)")
        ids: dict[int, int] = {}
        for ch, msg in pairs:
            if ch.id not in ids:
                ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, 0, dict(ch.metadata))
            w.add_message(ids[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    kept, k = p.with_name(f"{p.stem}.cut.mcap"), 2  # recording.cut.mcap (CUT_NAME)
    while kept.exists():
        kept, k = p.with_name(f"{p.stem}.cut-{k}.mcap"), k + 1
    os.rename(p, kept)  # first the original aside (never overwritten), then the complete file in its place
    os.replace(tmp, p)
    return p, kept, len(pairs)


def read_recording(path) -> list[RecordedMessage]:
    """Every message of a recording (a run directory or the ``.mcap`` file), in log-time order (a cut file is
    read up to its last complete chunk: :func:`open_recording` says whether it was)."""
    return open_recording(path).messages


class ReplaySchedule:
    """When each recorded message is due for one client: ``(log_time - first) / speed`` after its start."""

    def __init__(self, messages: list[RecordedMessage], speed: float = 1.0):
        self.messages = messages
        self.speed = check_positive(speed, "--speed")
        self.t0_ns = messages[0].log_time_ns if messages else 0

    def due_s(self, index: int) -> float:
        return (self.messages[index].log_time_ns - self.t0_ns) * 1e-9 / self.speed

    def __len__(self) -> int:
        return len(self.messages)


class StreamMonitor:
    """Devices, types, counts, rates (over the last ``window_s``) and last sender timestamps of a stream."""

    def __init__(self, window_s: float = 1.0):
        self.window_s = check_positive(window_s, "--interval")
        self.count: collections.Counter = collections.Counter()
        self.last_timestamp_s: dict[tuple[str, str], float] = {}
        self._recent: dict[tuple[str, str], collections.deque] = collections.defaultdict(collections.deque)

    def add(self, device: str, type_name: str, timestamp_s: float, rx_ns: int) -> None:
        key = (device, type_name)
        self.count[key] += 1
        self.last_timestamp_s[key] = timestamp_s
        q = self._recent[key]
        q.append(rx_ns)
        while q and q[0] < rx_ns - self.window_s * 1e9:
            q.popleft()

    def rate_hz(self, key, now_ns: int) -> float:
        q = self._recent[key]
        while q and q[0] < now_ns - self.window_s * 1e9:
            q.popleft()
        return len(q) / self.window_s

    def rows(self, now_ns: int) -> list[dict]:
        return [
            {
                "device": d,
                "type": t,
                "count": self.count[(d, t)],
                "rate_hz": round(self.rate_hz((d, t), now_ns), 2),
                "last_timestamp_s": round(self.last_timestamp_s[(d, t)], 6),
            }
            for d, t in sorted(self.count)
        ]
