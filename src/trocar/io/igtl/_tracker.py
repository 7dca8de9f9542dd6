"""A tracked tool from OpenIGTLink (PLUS Toolkit, or any sender of TRANSFORM / POSITION messages).

PLUS conventions (PlusLib ``CommonCoordinateSystems.dox``, ``vtkPlusIgtlMessageCommon.cxx``):
transforms are named ``<Tool>To<Frame>`` (``NeedleToTracker``, ``StylusTipToReference``), translations
are in millimetres, and each TRANSFORM of header version 2 carries ``TransformStatus`` metadata
(``OK``, or ``MISSING`` / ``INVALID`` / ``OUT_OF_VIEW`` ...; older PLUS also ``TransformValid``). Here:

- millimetres are converted to metres once, in this module: ``T_world_tool = T_world_tracker @
  T_tracker_tool`` with ``T_tracker_tool``'s translation / 1000;
- a status other than OK is an *invalid sample* (``valid=False``, no pose) that never reaches a filter;
  a ``Units`` metadata value other than millimetres is rejected (:class:`UnitsError`, counted);
- the sender's timestamp (``t_sender_s``, its clock) and the receive time (``t_rx_s``, trocar's clock:
  ``time.monotonic()`` minus ``t0_s``) are both kept. The clock offset is the sliding-window minimum
  of ``t_rx - t_sender`` (the sample that travelled fastest bounds the offset; the window follows clock
  drift): ``t_s = t_sender + offset`` is the capture time on trocar's clock, never later than ``t_rx``.
  Without a sender timestamp (0) ``t_s = t_rx``. Messages read together (a backlog at connect, a burst after
  a stall) update the offset all at once before any is stamped (:meth:`IgtlTrackerSource.observe_clock`):
  stamped one by one, each message of a backlog would be the window's newest minimum when it is stamped, and
  every one would look as fresh as its receipt.

No rate is assumed (an Aurora streams about 40 Hz, PLUS polls NDI at 50 Hz by default, a miniBIRD
144 Hz); ``expected_period_s``, if given, only sets the dead-peer timeout ``max(100 ms, 5 periods)``.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive, check_transform
from trocar.errors import ValidationError
from trocar.io.igtl._address import parse_connect
from trocar.io.igtl._client import IgtlClient
from trocar.io.igtl._codec import Message
from trocar.io.igtl._content import Position, Transform
from trocar.io.igtl._endpoint import Received
from trocar.io.igtl._errors import UnitsError
from trocar.system import Record

_MM = {"mm", "millimeter", "millimeters", "millimetre", "millimetres"}


@dataclass(frozen=True)
class TrackerSample(Record):
    """One tracker update, in the units and frames of trocar (m, world frame, s on trocar's clock).

    ``t_s`` and ``p_m`` are what :meth:`~trocar.sim.image_guided.tips.TipFusion.em` and
    :meth:`~trocar.perception.ToolKalmanFilter.update_tracker` take (the simulated EM sensor's shape).
    ``p_m`` / ``T_world_tool`` are None for an invalid sample. A port record of the component
    contract (arrays frozen): a wall-clock executor injects it into an
    :class:`~trocar.system.ExternalSource` whose ``initial`` is :meth:`none`.
    """

    device: str
    t_s: float
    p_m: np.ndarray | None
    T_world_tool: np.ndarray | None
    valid: bool
    status: str
    t_sender_s: float
    t_rx_s: float

    @classmethod
    def none(cls, device: str) -> TrackerSample:
        """ "No sample yet" (``t_s = -inf``, invalid): an ExternalSource's initial output."""
        return cls(device, -math.inf, None, None, False, "NONE", 0.0, -math.inf)


class ClockOffset:
    """Sliding-window minimum of ``t_rx - t_sender`` (s) over the last ``window_s`` of receive time."""

    def __init__(self, window_s: float = 10.0):
        self.window_s = check_positive(window_s, "window_s")
        self._q: collections.deque[tuple[float, float]] = collections.deque()  # (t_rx, d), d increasing

    def update(self, t_rx_s: float, t_sender_s: float) -> float:
        d = t_rx_s - t_sender_s
        while self._q and self._q[-1][1] >= d:
            self._q.pop()
        self._q.append((t_rx_s, d))
        while self._q[0][0] < t_rx_s - self.window_s:
            self._q.popleft()
        return self._q[0][1]

    @property
    def offset_s(self) -> float | None:
        return self._q[0][1] if self._q else None


def sample_status(metadata: dict[str, str]) -> str:
    """PLUS's status of a transform: ``TransformStatus``, else ``TransformValid`` (true/false), else OK;
    raises :class:`UnitsError` when a ``Units`` entry is not millimetres."""
    lower = {k.lower(): v for k, v in metadata.items()}
    for key in ("units", "unit", "lengthunit", "lengthunits"):
        if key in lower and lower[key].strip().lower() not in _MM:
            raise UnitsError(f"Expected Units metadata 'mm' (PLUS and Slicer send millimetres), got {lower[key]!r}")
    if "transformstatus" in lower:
        return lower["transformstatus"].strip().upper() or "INVALID"
    if "transformvalid" in lower:
        return "OK" if lower["transformvalid"].strip().lower() in ("1", "true", "yes") else "INVALID"
    return "OK"


class IgtlTrackerSource:
    """Tool poses of one device from an OpenIGTLink server, as :class:`TrackerSample` in metres.

    Parameters
    ----------
    address : str
        ``igtl://HOST:PORT`` of the server (PLUS's ``ListeningPort``, default 18944).
    device : str
        The transform's device name, e.g. ``"NeedleToTracker"`` (required; other devices are ignored).
    T_world_tracker : array-like (4, 4), m, optional
        Registration of the tracker frame into trocar's world frame (default identity).
    expected_period_s : float, optional
        Expected update period (dead-peer timeout ``max(0.1, 5 periods)``); no rate is assumed otherwise.
    t0_s : float
        Origin of trocar's clock on ``time.monotonic()`` (default 0).
    offset_window_s : float
        Window of the clock-offset minimum (default 10 s).
    client : IgtlClient, optional
        An existing client to read from (tests); by default one is made from ``address``.
    """

    def __init__(
        self,
        address: str,
        device: str,
        *,
        T_world_tracker=None,
        expected_period_s: float | None = None,
        t0_s: float = 0.0,
        offset_window_s: float = 10.0,
        client: IgtlClient | None = None,
        **client_kwargs,
    ):
        if not isinstance(device, str) or not device or len(device.encode("utf-8")) > 20:
            raise ValidationError(
                f"Expected device to be a device name of 1-20 bytes (e.g. 'NeedleToTracker'), got {device!r}"
            )
        self.device = device
        self.T_world_tracker = (
            np.eye(4) if T_world_tracker is None else check_transform(T_world_tracker, "T_world_tracker")
        )
        self.t0_s = float(t0_s)
        self.clock = ClockOffset(offset_window_s)
        if client is None:
            host, port = parse_connect(address)
            client = IgtlClient(host, port, expected_period_s=expected_period_s, **client_kwargs)
        self.client = client
        self.counts: collections.Counter = collections.Counter()
        self.latest: TrackerSample | None = None

    # ------------------------------------------------------------------ transport
    def start(self) -> IgtlTrackerSource:
        """Receive in a background thread (otherwise call :meth:`pump` from the loop)."""
        self.client.start()
        return self

    def pump(self, timeout_s: float = 0.0) -> int:
        return self.client.pump(timeout_s)

    def close(self) -> None:
        self.client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ samples
    def _tracker_pose_mm(self, msg: Message) -> np.ndarray:
        c = msg.content
        if isinstance(c, Transform):
            return c.matrix
        q = np.asarray(c.quaternion_xyzw, dtype=float)
        x, y, z, w = q / np.linalg.norm(q)
        T = np.eye(4)
        T[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        T[:3, 3] = c.position
        return T

    def observe_clock(self, recs) -> None:
        """Update the clock offset from received records of this source's device without stamping them.

        Call it on a batch read together before :meth:`sample_from` on each of them (:meth:`poll` does): the
        offset is then the batch's minimum of ``t_rx - t_sender``, and the older messages of a backlog get
        their true (older) capture times instead of their receipt time. Records of other devices or types,
        and messages without a sender timestamp, are skipped.
        """
        for rec in recs:
            msg = rec.message
            if msg.device_name != self.device or not isinstance(msg.content, (Transform, Position)):
                continue
            t_send = float(msg.timestamp_s)
            if t_send > 0:
                self.clock.update(rec.rx_ns * 1e-9 - self.t0_s, t_send)

    def sample_from(self, rec: Received) -> TrackerSample | None:
        """The sample of one received message (None: another device or type, or rejected units)."""
        msg = rec.message
        if msg.device_name != self.device or not isinstance(msg.content, (Transform, Position)):
            self.counts["ignored"] += 1
            return None
        try:
            status = sample_status(msg.metadata)
        except UnitsError as exc:
            self.counts[exc.kind] += 1
            self.client.stats[exc.kind] += 1
            self.client.log_event(exc.kind, f"{rec.peer} {msg.device_name}: {exc}")
            return None
        t_rx = rec.rx_ns * 1e-9 - self.t0_s
        t_send = float(msg.timestamp_s)
        if t_send > 0:
            t_s = min(t_rx, t_send + self.clock.update(t_rx, t_send))
        else:
            t_s = t_rx
        if status != "OK":
            self.counts["invalid"] += 1
            s = TrackerSample(self.device, t_s, None, None, False, status, t_send, t_rx)
        else:
            T = self._tracker_pose_mm(msg).copy()
            T[:3, 3] *= 1e-3  # mm on the wire -> m
            T_world_tool = self.T_world_tracker @ T
            self.counts["valid"] += 1
            s = TrackerSample(self.device, t_s, T_world_tool[:3, 3].copy(), T_world_tool, True, status, t_send, t_rx)
        self.latest = s
        return s

    def poll(self, timeout_s: float = 0.0) -> list[TrackerSample]:
        """Every sample received since the last call, oldest first (waits up to ``timeout_s`` for the first)."""
        out = []
        first = self.client.get(timeout_s)
        recs = ([first] if first is not None else []) + self.client.drain()
        self.observe_clock(recs)
        for rec in recs:
            s = self.sample_from(rec)
            if s is not None:
                out.append(s)
        return out

    def feed(self, target, R=None, samples: list[TrackerSample] | None = None) -> int:
        """Fuse the new valid samples into ``target`` exactly as the simulated EM sensor is fused:
        ``target.em(t_s, p_m)`` (a :class:`~trocar.sim.image_guided.tips.TipFusion`) or
        ``target.update_tracker(t_s, p_m, R, source=device)`` (a :class:`~trocar.perception.ToolKalmanFilter`,
        ``R`` in m^2 required). Returns how many were fused (invalid samples never are)."""
        samples = self.poll() if samples is None else samples
        n = 0
        for s in samples:
            if not s.valid:
                continue
            if hasattr(target, "em"):
                target.em(s.t_s, s.p_m)
            else:
                target.update_tracker(s.t_s, s.p_m, R, source=self.device)
            n += 1
        return n

    def time_now_s(self) -> float:
        """trocar's clock now (``time.monotonic() - t0_s``)."""
        return time.monotonic() - self.t0_s
