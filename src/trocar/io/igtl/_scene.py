"""trocar's scene out to 3D Slicer (OpenIGTLinkIF makes one scene node per device name).

Sent, in millimetres, in Slicer's ``Reference`` frame (``T_reference_world`` maps trocar's world frame
into it; default identity):

==========================  =========  ====================================================
device                      type       what
==========================  =========  ====================================================
``TipToReference``          TRANSFORM  fused tip; z axis along the tip direction when given
``TipGoalToReference``      TRANSFORM  the desired tip (operator command after the fixture)
``WristToReference``        TRANSFORM  the wrist; z axis along the shaft when given
``WallToReference``         TRANSFORM  forbidden-region wall: origin on the plane, z = its normal
``TrackedSurface``          POLYDATA   the tracked tissue surface (grid of points, triangulated)
``Targets``                 POINT      targets
``ControllerState``         STRING     ``ENABLED`` / ``HOLD`` / ``FAULT`` and the active fallback
==========================  =========  ====================================================

Send on change with a rate cap: a value equal to the last one sent is not sent again; a change
within ``1 / max_rate_hz`` of the last send of that device waits (the newest value wins) and goes
out on a later :meth:`publish` / :meth:`flush`.

The desired tip is ``TipGoalToReference``: the name ``TipDesiredToReference`` is 21 bytes and the
header's device-name field holds 20 (``char[20]`` in both header versions). A call never blocks: the client writes what the
socket takes, and a slow or dead peer makes its bounded queue drop the oldest messages (counted
in :attr:`dropped`, logged).
"""

from __future__ import annotations

import time

import numpy as np

from trocar._validation import check_positive, check_transform, check_unit_vector, check_vector
from trocar.errors import ValidationError
from trocar.geometry import Plane
from trocar.io.igtl._address import parse_connect
from trocar.io.igtl._client import IgtlClient
from trocar.io.igtl._codec import Message, encode
from trocar.io.igtl._content import PointItem, Points, String, Transform
from trocar.io.igtl._polydata import PolyData, mesh_grid

__all__ = ["IgtlScenePublisher", "frame_with_z", "DEVICES"]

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
    z = check_unit_vector(z, "direction")
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class IgtlScenePublisher:
    """Publish the control scene to an OpenIGTLink server (3D Slicer's connector in server mode).

    Parameters
    ----------
    address : str
        ``igtl://HOST:PORT`` (Slicer's default server port is 18944).
    T_reference_world : array-like (4, 4), m, optional
        World -> Slicer Reference frame (default identity).
    max_rate_hz : float
        Cap per device (default 60 Hz; Slicer redraws at its 5 ms polling at most, assumption).
    out_queue : int
        Outgoing queue bound (oldest dropped beyond it).
    thread : bool
        Run the client's I/O in a background thread (default True: the control loop only encodes).
    clock : callable, optional
        Monotonic seconds for the rate cap (default ``time.monotonic``).
    """

    def __init__(
        self,
        address: str,
        *,
        T_reference_world=None,
        max_rate_hz: float = 60.0,
        out_queue: int = 64,
        header_version: int = 1,
        thread: bool = True,
        clock=None,
        client: IgtlClient | None = None,
    ):
        self.T_reference_world = (
            np.eye(4) if T_reference_world is None else check_transform(T_reference_world, "T_reference_world")
        )
        self.min_period_s = 1.0 / check_positive(max_rate_hz, "max_rate_hz")
        if header_version not in (1, 2):
            raise ValidationError(f"Expected header_version 1 or 2, got {header_version!r}")
        self.header_version = header_version
        self.clock = clock or time.monotonic
        if client is None:
            host, port = parse_connect(address)
            client = IgtlClient(host, port, out_queue=out_queue)
        self.client = client
        if thread:
            client.start()
        self._last_sent: dict[str, bytes] = {}
        self._last_t: dict[str, float] = {}
        self._pending: dict[str, Message] = {}
        self.sent = 0
        self.skipped_unchanged = 0

    @property
    def dropped(self) -> int:
        """Scene messages dropped because the peer did not keep up."""
        return self.client.stats["send_dropped"]

    # ------------------------------------------------------------------ frames
    def _T_mm(self, R_world, p_world) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = R_world
        T[:3, 3] = check_vector(p_world, "position")
        T = self.T_reference_world @ T
        T[:3, 3] *= 1e3
        return T

    def _pose(self, p_world, direction=None, R_world=None) -> Transform:
        if R_world is None:
            R_world = np.eye(3) if direction is None else frame_with_z(direction)
        return Transform(self._T_mm(R_world, p_world))

    # ------------------------------------------------------------------ sending
    def _offer(self, key: str, content) -> None:
        self._pending[DEVICES[key]] = Message(DEVICES[key], content, time.time(), header_version=self.header_version)

    def flush(self) -> int:
        """Send every pending change whose device is past its rate cap; returns how many were sent."""
        now = self.clock()
        n = 0
        for name in list(self._pending):
            if now - self._last_t.get(name, -np.inf) < self.min_period_s:
                continue
            msg = self._pending.pop(name)
            body = msg.content.pack()
            if self._last_sent.get(name) == body:
                self.skipped_unchanged += 1
                continue
            if self.client.send(encode(msg)):
                self._last_sent[name], self._last_t[name] = body, now
                self.sent += 1
                n += 1
            else:
                self._pending.setdefault(name, msg)  # not connected: keep the newest for later
        return n

    def publish(
        self,
        *,
        p_tip_world=None,
        tip_direction=None,
        p_tip_desired_world=None,
        p_wrist_world=None,
        wrist_direction=None,
        wall: Plane | None = None,
        surface_points_world=None,
        surface_stride: int = 4,
        targets_world=None,
        target_names=None,
        state: str | None = None,
        fallback: str | None = None,
    ) -> int:
        """Offer any of the scene's parts (m, world frame) and send what changed and is due.

        surface_points_world : (rows, cols, 3) grid of surface points (e.g. the tracked surface's ROI
            points mapped into the world frame), meshed every ``surface_stride``-th row and column.
        state, fallback : controller state (``ENABLED`` / ``HOLD`` / ``FAULT``) and the active fallback.
        """
        if p_tip_world is not None:
            self._offer("tip", self._pose(p_tip_world, tip_direction))
        if p_tip_desired_world is not None:
            self._offer("desired", self._pose(p_tip_desired_world))
        if p_wrist_world is not None:
            self._offer("wrist", self._pose(p_wrist_world, wrist_direction))
        if wall is not None:
            self._offer("wall", self._pose(wall.point, wall.normal))
        if surface_points_world is not None:
            P, tri = mesh_grid(surface_points_world, surface_stride)
            P_ref = (P @ self.T_reference_world[:3, :3].T + self.T_reference_world[:3, 3]) * 1e3
            self._offer("surface", PolyData.from_triangles(P_ref, tri))
        if targets_world is not None:
            T = np.atleast_2d(np.asarray(targets_world, dtype=float))
            names = list(target_names) if target_names is not None else [f"T{i + 1}" for i in range(len(T))]
            if len(names) != len(T):
                raise ValidationError(f"Expected {len(T)} target_names, got {len(names)}")
            items = tuple(PointItem(n, self._T_mm(np.eye(3), p)[:3, 3], "Targets") for n, p in zip(names, T))
            self._offer("targets", Points(items))
        if state is not None:
            self._offer("state", String(state if fallback is None else f"{state} fallback={fallback}"))
        return self.flush()

    def close(self) -> None:
        self.client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
