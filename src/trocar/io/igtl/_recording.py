"""Record OpenIGTLink streams into MCAP, read them back, pace a replay, and summarise a live stream.

``recording.mcap``: one channel per (device name, message type), topic = the device name, message
encoding ``openigtlink`` (the raw message bytes, header and body, exactly as received; no schema),
channel metadata ``{"type": ...}``. Each message's ``log_time`` is its receive time (ns since 1970:
the monotonic receive time shifted by the wall-clock offset taken once when the recorder opened, so
intervals are those of the monotonic clock), ``publish_time`` the sender's header timestamp (ns).
Readers that do not know OpenIGTLink still list devices, counts and times (Foxglove, ``mcap info``).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from pathlib import Path

from trocar._optional import available, require
from trocar._validation import check_positive
from trocar.errors import MissingExtraError, ValidationError
from trocar.io.igtl._header import Header

__all__ = [
    "require_mcap",
    "RECORDING_NAME",
    "MESSAGE_ENCODING",
    "McapRecorder",
    "RecordedMessage",
    "read_recording",
    "ReplaySchedule",
    "StreamMonitor",
]

RECORDING_NAME = "recording.mcap"
MESSAGE_ENCODING = "openigtlink"


def require_mcap(purpose: str, module: str = "mcap"):
    """Import ``module`` of the mcap package, or raise one line naming the ``igtl`` extra (which holds it)."""
    if not available("mcap"):
        raise MissingExtraError(f"mcap is not installed for {purpose}: pip install 'trocar[igtl]'", extra="igtl")
    return require(module, purpose)


class McapRecorder:
    """Write every received OpenIGTLink frame to an MCAP file (use as the endpoint's ``on_frame`` tap)."""

    def __init__(self, path):
        mcap_writer = require_mcap("recording OpenIGTLink to MCAP", "mcap.writer")
        self.path = Path(path)
        self._f = open(self.path, "wb")
        self._w = mcap_writer.Writer(self._f)
        self._w.start(profile="", library="trocar.io.igtl")
        self._channels: dict[tuple[str, str], int] = {}
        self._seq: collections.Counter = collections.Counter()
        self._epoch_minus_mono_ns = time.time_ns() - time.monotonic_ns()
        self.counts: collections.Counter = collections.Counter()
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


def read_recording(path) -> list[RecordedMessage]:
    """Every message of a recording (a run directory or the ``.mcap`` file), in log-time order."""
    mcap_reader = require_mcap("reading OpenIGTLink recordings", "mcap.reader")
    p = Path(path)
    if p.is_dir():
        p = p / RECORDING_NAME
    if not p.is_file():
        raise ValidationError(
            f"Expected a run directory holding {RECORDING_NAME} (from 'trocar igtl record'), got {str(path)!r}"
        )
    out = []
    with open(p, "rb") as f:
        try:
            for _, channel, msg in mcap_reader.make_reader(f).iter_messages(log_time_order=True):
                if channel.message_encoding != MESSAGE_ENCODING:
                    continue
                out.append(
                    RecordedMessage(msg.log_time, channel.topic, channel.metadata.get("type", ""), bytes(msg.data))
                )
        except Exception as exc:  # the mcap package raises its own exception types for a damaged file
            if isinstance(exc, (ValidationError, MemoryError)):
                raise
            raise ValidationError(f"Expected a readable MCAP file at {str(p)!r}, got: {exc}") from None
    return out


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
