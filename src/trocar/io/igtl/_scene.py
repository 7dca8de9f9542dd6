"""trocar's scene out to 3D Slicer (OpenIGTLinkIF makes one scene node per device name).

Sent, in millimetres, in Slicer's ``Reference`` frame (``T_reference_world`` maps trocar's world frame
into it; default identity):

==========================  =========  ====================================================
device                      type       what
==========================  =========  ====================================================
``TipToReference``          TRANSFORM  fused tip; z axis along the tip direction
``TipGoalToReference``      TRANSFORM  the desired tip (after the fixture); z axis along the shaft
``WristToReference``        TRANSFORM  the wrist; z axis along the shaft (the wrist sensor's direction)
``WallToReference``         TRANSFORM  forbidden-region wall: origin on the plane, z = its normal
``TrackedSurface``          POLYDATA   the tracked tissue surface (triangulated), capped on its own
``Targets``                 POINT      targets
``ControllerState``         STRING     ``ENABLED`` / ``HOLD`` / ``FAULT`` and the active fallback
==========================  =========  ====================================================

Two ways to Slicer, one publisher, both at once if asked: as a **client** of Slicer's OpenIGTLinkIF server
(``address="igtl://HOST[:PORT]"``, port 18945 by default, :data:`SLICER_PORT`) and as a **server**
(``serve="[HOST:]PORT"``, 18946 by default, :data:`SCENE_PORT`) that Slicer, or any number of clients,
connects to as it does to PlusServer (18944, :data:`PLUS_PORT`). A client that connects (or a client
connection that comes back) is sent the latest value of every device at once.

Send on change with a rate cap per device: a value equal to the last one sent is not sent again; the
sends of a device are scheduled on a grid of its period (``1 / max_rate_hz``; the surface
``1 / surface_rate_hz``): a change is sent at once when its slot is open, else it waits (the newest value
wins) and goes out at the next slot -- from the next :meth:`~IgtlScenePublisher.publish` /
:meth:`~IgtlScenePublisher.flush`, or from the publisher's timer thread (``timer=True``, the default on the
wall clock) at the slot's time. So changes offered faster than the cap go out at the cap's rate (a
"period since the last send" rule would send at the first offer after the period: 60 Hz on 144 Hz offers
gives every third offer, 48 Hz). One slot missed (a stalled tick) is caught up; a longer spell with nothing
sent restarts the grid at the next change (no burst after a quiet spell).

The desired tip is ``TipGoalToReference``: the name ``TipDesiredToReference`` is 21 bytes and the
header's device-name field holds 20 (``char[20]`` in both header versions). A call never blocks: the
endpoints write what the socket takes, and a slow or dead peer makes its bounded queue drop the oldest
messages (counted in :attr:`~IgtlScenePublisher.dropped`, logged).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from trocar._validation import (
    check_positive,
    check_rotation_matrix,
    check_transform,
    check_unit_vector,
)
from trocar.errors import ValidationError
from trocar.geometry import Plane
from trocar.io.igtl._address import DEFAULT_PORT, parse_connect, parse_serve
from trocar.io.igtl._client import IgtlClient
from trocar.io.igtl._codec import Message, encode
from trocar.io.igtl._content import PointItem, Points, String, Transform
from trocar.io.igtl._polydata import PolyData, mesh_grid, mesh_points

#: PlusServer's default listening port (OpenIGTLink's default).
PLUS_PORT = DEFAULT_PORT
#: The port to give 3D Slicer's OpenIGTLinkIF server (Slicer proposes 18944, which PLUS holds on one host).
SLICER_PORT = 18945
#: trocar's own scene server (``trocar live --scene-serve``).
SCENE_PORT = 18946

DEVICES = {
    "tip": "TipToReference",
    "desired": "TipGoalToReference",
    "wrist": "WristToReference",
    "wall": "WallToReference",
    "surface": "TrackedSurface",
    "targets": "Targets",
    "state": "ControllerState",
}


def frame_with_z(z) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z`` (the first column is the world x or y axis,
    whichever is less parallel to z, made orthogonal)."""
    z = check_unit_vector(z, "direction", atol=1e-3)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _client_address(address: str) -> tuple[str, int]:
    """``igtl://HOST[:PORT]`` -> ``(host, port)``, port :data:`SLICER_PORT` when not given."""
    what = "--publish igtl://HOST[:PORT] (3D Slicer's OpenIGTLinkIF server)"
    host, port = parse_connect(address, what)
    rest = str(address).strip()[len("igtl://") :].rstrip("/")
    explicit = ":" in rest and not (rest.startswith("[") and "]:" not in rest)
    return host, port if explicit else SLICER_PORT


def _rotation_matrix(kind: str, value) -> np.ndarray:
    return value if kind == "R" else frame_with_z(value) if kind == "z" else np.eye(3)


class _Device:
    """One device's sending state: its period, grid slot, pending change and last value sent."""

    __slots__ = ("name", "period_s", "due", "pending", "last_sig", "last_raw", "last_obj", "sent")

    def __init__(self, name: str, period_s: float):
        self.name, self.period_s = name, period_s
        self.due = -math.inf  # the next slot's time (clock of the publisher)
        self.pending: tuple | None = None  # (signature, make content, wall time of the value)
        self.last_sig: bytes | None = None  # signature of the last value sent
        self.last_raw: bytes | None = None  # its encoded message (for a client that connects later)
        self.last_obj = None  # the array object last offered (same object: unchanged, no comparison)
        self.sent = 0


class IgtlScenePublisher:
    """Publish the control scene to 3D Slicer: as a client of its server, as a server of our own, or both.

    Parameters
    ----------
    address : str, optional
        ``igtl://HOST[:PORT]`` of an OpenIGTLink server to connect to (3D Slicer's OpenIGTLinkIF in server
        mode; port :data:`SLICER_PORT` = 18945 when not given). Reconnects with backoff.
    serve : str or int, optional
        ``[HOST:]PORT`` to listen on (host 127.0.0.1 unless given; ``0.0.0.0`` for every interface; port 0:
        any free one, read back from ``server.port``). Every client that connects gets the scene, starting
        with the latest value of every device. At least one of ``address``, ``serve``, ``client``, ``server``.
    T_reference_world : array-like (4, 4), m, optional
        World -> Slicer Reference frame (default identity).
    max_rate_hz : float
        Cap per device of the poses, targets and state (default 60 Hz).
    surface_rate_hz : float
        Cap of ``TrackedSurface`` (default 12 Hz: the surface tracker updates at 30 Hz; a POLYDATA is
        re-rendered by Slicer on arrival; 12 keeps a measured rate above 10 Hz with the cap's 5 % tolerance).
    out_queue : int
        Outgoing queue bound per connection (oldest dropped beyond it).
    header_version : int
        1 (default; Debian's library 1.11 and every Slicer) or 2 (metadata-capable).
    thread : bool
        Run the endpoints' I/O in background threads (default True: the control loop only encodes). With
        False the caller pumps :attr:`client` / :attr:`server` (:meth:`pump`).
    timer : bool, optional
        A thread that sends a held change at its slot's time when no :meth:`publish` comes (default: on
        with ``thread`` and the wall clock, off with a ``clock`` of the caller's).
    clock : callable, optional
        Monotonic seconds for the rate cap (default ``time.monotonic``).
    allow : iterable of str, optional
        The server's peer allow-list (addresses or networks; default any).
    client, server : Endpoint, optional
        Endpoints of the caller's instead of ``address`` / ``serve`` (the caller's own are not started).
    """

    def __init__(
        self,
        address: str | None = None,
        *,
        serve: str | int | None = None,
        T_reference_world=None,
        max_rate_hz: float = 60.0,
        surface_rate_hz: float = 12.0,
        out_queue: int = 64,
        header_version: int = 1,
        thread: bool = True,
        timer: bool | None = None,
        clock: Callable[[], float] | None = None,
        allow=None,
        client=None,
        server=None,
    ):
        self.T_reference_world = (
            np.eye(4) if T_reference_world is None else check_transform(T_reference_world, "T_reference_world")
        )
        self.min_period_s = 1.0 / check_positive(max_rate_hz, "max_rate_hz")
        self.surface_period_s = 1.0 / check_positive(surface_rate_hz, "surface_rate_hz")
        if header_version not in (1, 2):
            raise ValidationError(f"Expected header_version 1 or 2, got {header_version!r}")
        if address is None and serve is None and client is None and server is None:
            raise ValidationError("Expected an address igtl://HOST[:PORT] or serve=[HOST:]PORT, got neither")
        self.header_version = header_version
        self.clock = clock or time.monotonic
        self._lock = threading.RLock()
        self._devices = {
            key: _Device(name, self.surface_period_s if key == "surface" else self.min_period_s)
            for key, name in DEVICES.items()
        }
        self._directions: dict[str, np.ndarray] = {}  # the last direction given per pose (kept when None)
        self.sent = 0
        self.skipped_unchanged = 0
        self.greeted = 0  # latest-state messages sent to connecting clients
        self.client, self.server = self._endpoints(address, serve, out_queue, allow, client, server, thread)
        self._connects = {id(ep): ep.stats["connected"] for ep in self.endpoints}
        self._closing = False
        self._timer_event = threading.Event()
        self._timer_due = math.inf
        self._timer = None
        if timer if timer is not None else (thread and clock is None):
            self._timer = threading.Thread(target=self._timer_run, name="igtl-scene-timer", daemon=True)
            self._timer.start()

    def _endpoints(self, address, serve, out_queue, allow, client, server, thread):
        """The client and the server the scene goes to (made from the addresses unless given)."""
        made = None
        if client is None and address is not None:
            host, port = _client_address(address)
            client = made = IgtlClient(host, port, out_queue=out_queue, receive=False)
        if server is None and serve is not None:
            from trocar.io.igtl._server import IgtlServer

            host, port = parse_serve(serve, "--scene-serve [HOST:]PORT")
            try:
                server = IgtlServer(host, port, allow=allow, out_queue=out_queue, receive=False, on_connect=self._greet)
            except ValidationError as exc:
                if made is not None:
                    made.close()
                raise ValidationError(str(exc).replace("--serve", "--scene-serve", 1)) from None
            if thread:
                server.start()
        elif server is not None and getattr(server, "on_connect_cb", False) is None:
            server.on_connect_cb = self._greet
        if made is not None and thread:
            made.start()
        return client, server

    @property
    def endpoints(self) -> list:
        """The client and / or the server, whichever there are."""
        return [ep for ep in (self.client, self.server) if ep is not None]

    @property
    def dropped(self) -> int:
        """Scene messages dropped because a peer did not keep up."""
        return sum(ep.stats["send_dropped"] for ep in self.endpoints)

    @property
    def peers(self) -> int:
        """Connections the scene goes to now (Slicer's server, clients of ours)."""
        return sum(len(ep.connections) for ep in self.endpoints)

    @property
    def addresses(self) -> list[str]:
        """Where the scene goes, for a status line: ``igtl://HOST:PORT`` (client), ``serving HOST:PORT``."""
        out = [] if self.client is None else [f"igtl://{self.client.address}"]
        return out + ([] if self.server is None else [f"serving {self.server.address}"])

    def summary(self) -> dict:
        """Counts for a run's summary: messages sent to at least one peer (in all and per device), unchanged
        values not sent again, drops, peers now, latest-state messages sent to connecting clients, the caps."""
        with self._lock:
            per = {d.name: d.sent for d in self._devices.values()}
        return {
            "addresses": self.addresses,
            "sent": self.sent,
            "sent_per_device": per,
            "skipped_unchanged": self.skipped_unchanged,
            "dropped": self.dropped,
            "peers": self.peers,
            "greeted": self.greeted,
            "max_rate_hz": 1.0 / self.min_period_s,
            "surface_rate_hz": 1.0 / self.surface_period_s,
        }

    # ------------------------------------------------------------------ frames
    def _rotation(self, key: str, direction, R_world, fallbacks=()):
        """The pose's rotation, resolved now, built when sent: ``("R", R_world)``, else ``("z", direction)``
        (z along it), else along the last direction given for this pose (or, for the goal, the shaft's, then
        the tip's), else ``("I", None)`` (identity)."""
        if R_world is not None:
            return "R", check_rotation_matrix(R_world, f"R_{key}_world", atol=1e-5)
        if direction is not None:
            d = np.asarray(direction, dtype=float)
            if d.shape != (3,):
                raise ValidationError(f"Expected {key}_direction of shape (3,), got shape {d.shape}")
            x, y, z = float(d[0]), float(d[1]), float(d[2])
            n = math.sqrt(x * x + y * y + z * z)
            if math.isfinite(n):  # a NaN direction (an invalid sample) keeps the last one
                if abs(n - 1.0) > 1e-3:
                    raise ValidationError(
                        f"Expected {key}_direction to be a unit vector (norm 1 within 1e-3), got {d} with norm {n:.6g}"
                    )
                self._directions[key] = d / n
        for k in (key, *fallbacks):
            if k in self._directions:
                return "z", self._directions[k]
        return "I", None

    def _pose(self, key: str, p_world, direction=None, R_world=None, fallbacks=()) -> None:
        p = np.asarray(p_world, dtype=float)
        if p.shape != (3,) or not math.isfinite(float(p[0]) + float(p[1]) + float(p[2])):
            raise ValidationError(f"Expected p_{key}_world a finite vector of shape (3,), got {p_world!r}")
        kind, R = self._rotation(key, direction, R_world, fallbacks)
        sig = p.tobytes() + kind.encode() + (b"" if R is None else R.tobytes())
        self._offer(key, sig, lambda: Transform(self._T_mm(_rotation_matrix(kind, R), p)))

    def _T_mm(self, R_world, p_world) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = R_world
        T[:3, 3] = p_world
        T = self.T_reference_world @ T
        T[:3, 3] *= 1e3
        return T

    # ------------------------------------------------------------------ sending
    def _offer(self, key: str, sig: bytes, make: Callable, obj=None) -> None:
        """Hold a new value of ``key`` (``sig`` identifies it; ``make()`` builds its content when it is sent)."""
        d = self._devices[key]
        if obj is not None and obj is d.last_obj:
            return  # the very array offered before: unchanged
        d.last_obj = obj
        if sig == d.last_sig:
            d.pending = None  # back to what was sent: nothing to send
            self.skipped_unchanged += 1
            return
        d.pending = (sig, make, time.time())

    def _send_device(self, d: _Device, now: float) -> int:
        """Send ``d``'s held change (its slot is open); returns the number of connections it went to."""
        sig, make, t_wall = d.pending
        d.pending = None
        raw = encode(Message(d.name, make(), t_wall, header_version=self.header_version))
        n = sum(ep.send(raw) for ep in self.endpoints)
        d.last_sig, d.last_raw = sig, raw
        d.sent += n > 0
        # the grid: the next slot one period on (a send one slot late, e.g. after a stalled tick, is caught up:
        # the next goes out at its own slot), unless more than a whole slot passed unused (then from now)
        d.due = d.due + d.period_s if now - d.due < 2.0 * d.period_s else now + d.period_s
        return n

    def flush(self) -> int:
        """Send every held change whose slot is open; returns how many went to at least one peer."""
        with self._lock:
            self._greet_reconnected()
            now = self.clock()
            n = 0
            next_due = math.inf
            for d in self._devices.values():
                if d.pending is None:
                    continue
                if now >= d.due:
                    if self._send_device(d, now):
                        n += 1
                else:
                    next_due = min(next_due, d.due)
            self.sent += n
        if self._timer is not None and next_due < self._timer_due:
            self._timer_due = next_due
            self._timer_event.set()
        return n

    def _timer_run(self) -> None:
        """Send held changes at their slots' times when no publish comes first."""
        while not self._closing:
            with self._lock:
                due = min((d.due for d in self._devices.values() if d.pending is not None), default=math.inf)
                self._timer_due = due
            self._timer_event.wait(None if due == math.inf else max(0.0, due - self.clock()))
            self._timer_event.clear()
            if self._closing:
                return
            try:
                self.flush()
            except Exception:  # noqa: BLE001 - the timer must not die; the next publish raises it to the caller
                time.sleep(0.01)

    def _latest_raw(self, d: _Device) -> bytes | None:
        """The latest value of ``d`` as a message: its held change if it has one (not yet due under the rate
        cap), else the last one sent; ``None`` before any. A held change stays held for the other peers."""
        if d.pending is None:
            return d.last_raw
        _, make, t_wall = d.pending
        return encode(Message(d.name, make(), t_wall, header_version=self.header_version))

    def _greet(self, conn) -> None:
        """A client connected to our server: the latest value of every device (a held change included), now."""
        with self._lock:
            for d in self._devices.values():
                raw = self._latest_raw(d)
                if raw is not None and self.server is not None and self.server.send(raw, to=conn):
                    self.greeted += 1

    def _greet_reconnected(self) -> None:
        """The client connection came (back): the latest value of every device to it."""
        ep = self.client
        if ep is None or ep.stats["connected"] == self._connects[id(ep)] or not ep.connected:
            return
        self._connects[id(ep)] = ep.stats["connected"]
        for d in self._devices.values():  # the last sent: the flush that calls this sends what is held and due
            if d.last_raw is not None and ep.send(d.last_raw):
                self.greeted += 1

    def publish(
        self,
        *,
        p_tip_world=None,
        tip_direction=None,
        R_tip_world=None,
        p_tip_desired_world=None,
        desired_direction=None,
        R_desired_world=None,
        p_wrist_world=None,
        wrist_direction=None,
        R_wrist_world=None,
        wall: Plane | None = None,
        surface_points_world=None,
        surface_stride: int = 4,
        targets_world=None,
        target_names=None,
        state: str | None = None,
        fallback: str | None = None,
    ) -> int:
        """Offer any of the scene's parts (m, world frame) and send what changed and is due.

        Parameters
        ----------
        p_tip_world, tip_direction, R_tip_world : the tip; its z axis along ``tip_direction`` (unit), or the
            full rotation ``R_tip_world``; without either, the last direction given.
        p_tip_desired_world, desired_direction, R_desired_world : the goal tip, in the controller's frame:
            ``desired_direction`` (or ``R_desired_world``) if given, else the shaft's direction (the wrist's),
            else the tip's.
        p_wrist_world, wrist_direction, R_wrist_world : the wrist; z along the shaft (the direction the wrist
            sensor measures); without it, the last one given.
        wall : Plane, the forbidden-region wall (origin on the plane, z along its normal).
        surface_points_world : (rows, cols, 3) grid of surface points (meshed every ``surface_stride``-th row
            and column) or (N, 3) points (e.g. a tracked patch; meshed by a Delaunay triangulation in their
            best-fit plane). Non-finite points are left out.
        targets_world, target_names : (K, 3) targets and their names (default ``T1`` ... ``TK``).
        state, fallback : controller state (``ENABLED`` / ``HOLD`` / ``FAULT``) and the active fallback.

        Returns
        -------
        int
            Messages sent now to at least one peer.
        """
        with self._lock:
            if p_wrist_world is not None:
                self._pose("wrist", p_wrist_world, wrist_direction, R_wrist_world)
            elif wrist_direction is not None:
                self._rotation("wrist", wrist_direction, None)
            if p_tip_world is not None:
                self._pose("tip", p_tip_world, tip_direction, R_tip_world)
            elif tip_direction is not None:
                self._rotation("tip", tip_direction, None)
            if p_tip_desired_world is not None:
                self._pose("desired", p_tip_desired_world, desired_direction, R_desired_world, ("wrist", "tip"))
            if wall is not None:
                self._pose("wall", wall.point, wall.normal)
            if surface_points_world is not None:
                self._offer_surface(surface_points_world, surface_stride)
            if targets_world is not None:
                self._offer_targets(targets_world, target_names)
            if state is not None:
                text = str(state) if fallback is None else f"{state} fallback={fallback}"
                self._offer("state", text.encode(), lambda: String(text))
        return self.flush()

    def _offer_surface(self, points, stride: int) -> None:
        P = np.asarray(points, dtype=np.float64)
        if not (P.ndim == 3 and P.shape[2] == 3) and not (P.ndim == 2 and P.shape[1] == 3):
            raise ValidationError(
                f"Expected surface_points_world of shape (rows, cols, 3) or (N, 3), got shape {P.shape}"
            )
        if P.ndim == 3 and (P.shape[0] < 2 or P.shape[1] < 2):
            P = P.reshape(-1, 3)
        if P.size == 0:
            return  # no surface yet (the patch before the first tracked pair): nothing to show, nothing sent
        if isinstance(stride, bool) or int(stride) != stride or stride < 1:
            raise ValidationError(f"Expected surface_stride an integer >= 1, got {stride!r}")
        A, t = self.T_reference_world[:3, :3], self.T_reference_world[:3, 3]

        def make() -> PolyData:
            V, tri = mesh_grid(P, int(stride)) if P.ndim == 3 else mesh_points(P)
            return PolyData.from_triangles((V @ A.T + t) * 1e3, tri)

        sig = P.shape[0].to_bytes(4, "little") + int(stride).to_bytes(4, "little") + P.astype(np.float32).tobytes()
        self._offer("surface", sig, make, obj=points if isinstance(points, np.ndarray) else None)

    def _offer_targets(self, targets, names) -> None:
        T = np.atleast_2d(np.asarray(targets, dtype=float))
        if T.ndim != 2 or T.shape[1] != 3 or not np.all(np.isfinite(T)):
            raise ValidationError(f"Expected targets_world of shape (K, 3), finite, got shape {T.shape}")
        names = [str(n) for n in names] if names is not None else [f"T{i + 1}" for i in range(len(T))]
        if len(names) != len(T):
            raise ValidationError(f"Expected {len(T)} target_names, got {len(names)}")
        P = (T @ self.T_reference_world[:3, :3].T + self.T_reference_world[:3, 3]) * 1e3
        items = tuple(PointItem(n, p, "Targets") for n, p in zip(names, P))
        self._offer("targets", P.astype(np.float32).tobytes() + "\0".join(names).encode(), lambda: Points(items))

    def warm_up(self) -> None:
        """Build and encode one message of every kind the scene sends (nothing is sent), so that the first
        surface does not compile the POLYDATA checks or import the triangulation inside a control tick."""
        P = np.array([[0.0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [1e-3, 1e-3, 1e-4]])
        for V, tri in (mesh_points(P), mesh_grid(P.reshape(2, 2, 3), 1)):
            encode(Message("Warm", PolyData.from_triangles(V, tri), 0.0))
        encode(Message("Warm", Transform(self._T_mm(frame_with_z([0.0, 0.6, 0.8]), P[1])), 0.0))
        encode(Message("Warm", Points((PointItem("T1", P[1] * 1e3, "Targets"),)), 0.0))
        encode(Message("Warm", String("ENABLED"), 0.0))

    def pump(self, timeout_s: float = 0.0) -> None:
        """One I/O round of each endpoint (``thread=False`` only; with threads they pump themselves)."""
        for ep in self.endpoints:
            if not ep.threaded:
                ep.pump(timeout_s)

    def close(self) -> None:
        """Send what is held (regardless of the cap), stop the timer, close the endpoints."""
        self._closing = True
        self._timer_event.set()
        if self._timer is not None:
            self._timer.join(1.0)
        with self._lock:
            for d in self._devices.values():
                if d.pending is not None:
                    self.sent += bool(self._send_device(d, self.clock()))
        for ep in self.endpoints:
            ep.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_scene_publisher(
    publish: str | None = None, scene_serve: str | int | None = None, **kwargs
) -> IgtlScenePublisher | None:
    """The publisher of ``trocar live --publish igtl://HOST[:PORT]`` and / or ``--scene-serve [HOST:]PORT``.

    Parameters
    ----------
    publish : str, optional
        3D Slicer's OpenIGTLinkIF server to connect to (port 18945 when not given).
    scene_serve : str or int, optional
        Where trocar's own scene server listens (``[HOST:]PORT``, host 127.0.0.1 unless given).
    **kwargs
        Those of :class:`IgtlScenePublisher` (``T_reference_world``, ``max_rate_hz``, ``surface_rate_hz``, ...).

    Returns
    -------
    IgtlScenePublisher or None
        None when neither is given. A bad address raises :class:`~trocar.errors.ValidationError` naming the
        option; a port already taken raises it naming ``--scene-serve``.
    """
    if publish is None and scene_serve is None:
        return None
    return IgtlScenePublisher(publish, serve=scene_serve, **kwargs)
