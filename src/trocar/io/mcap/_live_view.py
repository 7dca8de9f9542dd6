"""A live Foxglove view of a running loop: the MCAP log's channels, served over the Foxglove WebSocket protocol.

:class:`LiveView` serves, with foxglove-sdk's WebSocket server, the same channels and message types as the MCAP
log (``docs/viewing.md``): the loop's per-tick rows become the ``/tf/*`` poses, ``/scene/rod``, the walls,
``/state`` and ``/events``; the tracked surface ``/scene/surface``; the endoscope's frames ``/camera/*`` and
``/tf/camera_*``. The messages are the :class:`~trocar.io.mcap.McapSink`'s (one code path): the view logs through
a sink on its own ``foxglove.Context``, to which the server is attached and, with ``mcap_path``, an MCAP file
too (the run's log then has exactly the live view's channels).

The loop never waits for it: the feed methods (:meth:`LiveView.row`, :meth:`~LiveView.surface`,
:meth:`~LiveView.frame`, :meth:`~LiveView.scene`) only append to a bounded queue (the oldest item dropped and
counted when it is full) and a background thread builds and logs the messages. That thread runs at
``SCHED_OTHER`` with a raised nice value, and starts the server itself, so the server's threads have the same
policy even when the caller runs under ``SCHED_FIFO``. Read-only: no capability is advertised (no client
publish, parameters, services); a client that subscribes late gets the port, the walls and the camera frames
again (:data:`~trocar.io.mcap._channels.LATCHED_TOPICS` and the walls).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from trocar.errors import ValidationError
from trocar.io.mcap._channels import LATCHED_TOPICS, WALLS

_ROW, _SURFACE, _FRAME, _SCENE, _STOP = range(5)
#: how long the background thread sleeps when its queue is empty (s): the view's added delay, at most
POLL_S = 0.004
#: the background thread's sleep after each item (s): it lets go of the GIL, so a loop thread waiting for the GIL
#: (after a select, a socket write, a numpy or numba call that released it) waits at most one item's messages
#: (0.1-0.5 ms), not the interpreter's switch interval (5 ms) while the view works through a backlog
YIELD_S = 0.0001


def parse_view_address(address: str | int) -> tuple[str, int]:
    """``[HOST:]PORT`` -> ``(host, port)``: host 127.0.0.1 unless given, port 0 picks a free one."""
    from trocar.io.igtl._address import parse_serve

    return parse_serve(address, "--foxglove [HOST:]PORT")


def _vector_columns(columns: Sequence[str], vectors) -> set[str]:
    if vectors is not None:
        return set(vectors)
    return {c for c in columns if c.startswith(("p_", "n_"))}


class LiveView:
    """A loop's live view: a Foxglove WebSocket server and, optionally, an MCAP file, fed without waiting.

    Parameters
    ----------
    address : str, int or None
        ``[HOST:]PORT`` to serve on (host 127.0.0.1 unless given; port 0 picks a free one, :attr:`port`). None:
        no server (only the MCAP file of ``mcap_path``).
    columns : sequence of str
        The names of a row's values, in order (``trocar live``'s ``trocar.bench.LIVE_COLUMNS``); ``t_s`` and the
        rest. A name in ``vectors`` (default: every name starting with ``p_`` or ``n_``) is a 3-vector (metres,
        world frame),
        logged as ``<name>_x/_y/_z`` (a pose in ``FRAMES`` becomes ``/tf/<frame>``, a wall in ``WALLS`` its
        scene); the others are ``/state`` fields and, for ``EVENT_COLUMNS``, ``/events``.
    scene : mapping, optional
        The static scene (``p_port_world``, ``wall_depth_m``, ``wall_size_m``, ``rod_diameter_m``,
        ``wall_moving``, ``camera``; as :class:`trocar.runner.Trace` ``.scene``); :meth:`scene` replaces it.
    mcap_path : path-like, optional
        Also write every message to this MCAP file (the same channels; ``docs/viewing.md``).
    metadata : mapping, optional
        The MCAP file's metadata records (name -> {key: value}).
    queue_size : int
        Items held for the background thread (rows, surfaces, frames) before the oldest is dropped.
    scene_period_s : float
        ``/scene/rod`` and a moving wall at most once per this period (the poses and ``/state`` every row).
    vectors : sequence of str, optional
        The vector columns, when the ``p_`` / ``n_`` rule does not fit.
    name : str
        The server's name (its ``serverInfo``).
    compression : {"zstd", "lz4", "none"}
        The MCAP file's chunk compression.
    nice : int
        The background thread's nice increment (0: none); it also leaves ``SCHED_FIFO`` for ``SCHED_OTHER``.

    Attributes
    ----------
    host, port : str, int
        Where the server listens (None without one).
    fed, dropped, logged : int
        Items put on the queue, dropped from it (the oldest, when full), handled by the thread.
    errors : int
        Items whose messages could not be built or logged (the first error in :attr:`last_error`).
    """

    def __init__(
        self,
        address: str | int | None,
        columns: Sequence[str],
        *,
        scene: Mapping[str, Any] | None = None,
        mcap_path=None,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        queue_size: int = 4096,
        scene_period_s: float = 1.0 / 30.0,
        vectors: Sequence[str] | None = None,
        name: str = "trocar",
        compression: str = "zstd",
        nice: int = 5,
    ):
        from trocar.io.mcap._writer import require_mcap_extra

        self.columns = tuple(str(c) for c in columns)
        if not self.columns or len(set(self.columns)) != len(self.columns):
            raise ValidationError(f"Expected columns non-empty and distinct, got {list(self.columns)}")
        if not (isinstance(queue_size, int) and 1 <= queue_size <= 1_000_000):
            raise ValidationError(f"Expected queue_size an int in [1, 1000000], got {queue_size!r}")
        if address is None and mcap_path is None:
            raise ValidationError("Expected an address to serve on or an mcap_path, got neither")
        self.host, self.port = (None, None) if address is None else parse_view_address(address)
        require_mcap_extra("foxglove", "the live Foxglove view")
        vec = _vector_columns(self.columns, vectors)
        self._vec_idx = [(i, c) for i, c in enumerate(self.columns) if c in vec]
        self._sca_idx = [(i, c) for i, c in enumerate(self.columns) if c not in vec]
        self._sink_columns = [x for c in self.columns for x in ((f"{c}_x", f"{c}_y", f"{c}_z") if c in vec else (c,))]
        if "t_s" not in self.columns:
            self._sink_columns.insert(0, "t_s")
        self._opts = dict(
            scene=dict(scene or {}),
            mcap_path=mcap_path,
            metadata=metadata,
            scene_period_s=scene_period_s,
            name=name,
            compression=compression,
            nice=int(nice),
        )
        self._q: deque = deque()
        self._cap = queue_size
        self._lock = threading.Lock()
        self._subscribed: set[str] = set()
        self.fed = self.dropped = self.logged = self.errors = 0
        self.last_error: BaseException | None = None
        self.closed = False
        self._server = self._sink = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="foxglove-live-view", daemon=True)
        self._thread.start()
        if not self._ready.wait(30.0):
            raise RuntimeError("the live view's thread did not start within 30 s")
        if self._start_error is not None:
            self._thread.join(5.0)
            raise self._start_error

    # ------------------------------------------------------------------ feed (the loop's thread: queue only)
    def _put(self, item: tuple) -> None:
        with self._lock:
            if len(self._q) >= self._cap:
                self._q.popleft()
                self.dropped += 1
            self._q.append(item)
            self.fed += 1

    def row(self, t_s: float, values: Sequence[Any]) -> None:
        """One row of the loop's table at ``t_s`` (s), ``values`` in :attr:`columns` order (vectors as 3
        values). Not copied: the caller does not change it afterwards."""
        self._put((_ROW, t_s, values))

    def surface(self, t_s: float, points_world_grid) -> None:
        """The tracked (or true) surface at ``t_s``: an ``(R, C, 3)`` grid of world points (m), copied;
        ``/scene/surface`` (nothing for a grid that is not finite)."""
        self._put((_SURFACE, t_s, np.array(points_world_grid, dtype=float)))

    def frame(self, t_s: float, left, right, calibration: Mapping[str, Any] | None = None) -> None:
        """One stereo pair at its capture time ``t_s``: 8-bit ``H x W`` (or ``H x W x 3``) images, copied, and the
        camera's calibration (``f_px``, ``cx_px``, ``cy_px``, ``cx_right_px`` optional, ``baseline_m``,
        ``center_world``, ``R_world_cam``; as ``scene["camera"]``; None: the scene's): ``/camera/*`` and, when
        it changes, ``/tf/camera_left``, ``/tf/camera_right``."""
        left = None if left is None else np.array(left, dtype=np.uint8)
        right = None if right is None else np.array(right, dtype=np.uint8)
        self._put((_FRAME, t_s, (left, right, None if calibration is None else dict(calibration))))

    def scene(self, scene: Mapping[str, Any]) -> None:
        """Replace the static scene (the port, the wall's size and depth, ``camera``; as ``Trace.scene``)."""
        self._put((_SCENE, 0.0, dict(scene)))

    @property
    def address(self) -> str | None:
        """``HOST:PORT`` of the server (None without one)."""
        return None if self.port is None else f"{self.host}:{self.port}"

    def stats(self) -> dict[str, Any]:
        """The counts (for a run's summary): fed, dropped, logged, errors, the server's address, the MCAP file."""
        p = self._opts["mcap_path"]
        return {
            "address": self.address,
            "fed": self.fed,
            "dropped": self.dropped,
            "logged": self.logged,
            "errors": self.errors,
            "last_error": None if self.last_error is None else f"{type(self.last_error).__name__}: {self.last_error}",
            "mcap": None if p is None else str(p),
        }

    def close(self, timeout_s: float = 30.0) -> None:
        """Handle what is queued, close the MCAP file and stop the server (idempotent)."""
        if self.closed:
            return
        self.closed = True
        with self._lock:
            self._q.append((_STOP, 0.0, None))
        self._thread.join(timeout_s)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ the background thread
    def _demote(self) -> None:
        """This thread (and the server's threads it starts) at SCHED_OTHER and a raised nice value."""
        try:
            if os.sched_getscheduler(0) != os.SCHED_OTHER:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        if self._opts["nice"]:
            try:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self._opts["nice"])
            except (AttributeError, OSError):
                pass

    def _start(self) -> None:
        import foxglove

        from trocar.io.mcap._writer import McapSink

        o = self._opts
        ctx = foxglove.Context()
        if self.port is not None:
            try:
                self._server = foxglove.start_server(
                    name=o["name"],
                    host=self.host,
                    port=self.port,
                    capabilities=[],  # read-only: no client publish, parameters, services, time, playback
                    server_listener=_Listener(self),
                    supported_encodings=[],
                    context=ctx,
                )
            except Exception as exc:  # noqa: BLE001 - one line naming the address
                raise ValidationError(f"Expected --foxglove {self.host}:{self.port} free to listen on: {exc}") from exc
            self.port = int(self._server.port)
        self._sink = McapSink(
            o["mcap_path"],
            o["scene"],
            self._sink_columns,
            metadata=o["metadata"],
            compression=o["compression"],
            scene_period_s=o["scene_period_s"],
            context=ctx,
        )

    def _run(self) -> None:
        self._demote()
        try:
            self._start()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the constructor
            self._start_error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            self._loop()
        finally:
            self._finish()

    def _loop(self) -> None:
        q, lock = self._q, self._lock
        while True:
            with lock:
                item = q.popleft() if q else None
            if item is None:
                self._resend()
                time.sleep(POLL_S)
                continue
            if item[0] == _STOP:
                return
            try:
                self._handle(item)
            except Exception as exc:  # noqa: BLE001 - a viewer's trouble never reaches the loop
                self.errors += 1
                if self.last_error is None:
                    self.last_error = exc
            self.logged += 1
            time.sleep(YIELD_S)

    def _finish(self) -> None:
        try:
            if self._sink is not None:
                self._sink.close()
        finally:
            if self._server is not None:
                self._server.stop()

    def _handle(self, item: tuple) -> None:
        kind, t_s, data = item
        sink = self._sink
        if kind == _ROW:
            sink.tick(self._row_dict(t_s, data))
        elif kind == _SURFACE:
            sink.surface(t_s, data)
        elif kind == _FRAME:
            left, right, cal = data
            sink.frame(t_s, left, right, None, camera=cal)
        elif kind == _SCENE:
            sink.set_scene(data)

    def _row_dict(self, t_s: float, values: Sequence[Any]) -> dict[str, Any]:
        row: dict[str, Any] = {"t_s": float(t_s)}
        for i, c in self._sca_idx:
            row[c] = values[i]
        row["t_s"] = float(t_s)
        for i, c in self._vec_idx:
            v = values[i]
            if v is None:
                row[f"{c}_x"] = row[f"{c}_y"] = row[f"{c}_z"] = math.nan
            else:
                row[f"{c}_x"], row[f"{c}_y"], row[f"{c}_z"] = float(v[0]), float(v[1]), float(v[2])
        return row

    def _resend(self) -> None:
        """The latched topics a client subscribed to since the last round, logged again."""
        if not self._subscribed:
            return
        with self._lock:
            topics, self._subscribed = self._subscribed, set()
        for topic in topics:
            self._sink.resend(topic)


class _Listener:
    """The server's callbacks: a subscription to a latched topic asks for its newest message again."""

    _latched = frozenset((*LATCHED_TOPICS, *WALLS))

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        topic = getattr(channel, "topic", None)
        if topic in self._latched:
            with self.view._lock:
                self.view._subscribed.add(topic)

    def on_unsubscribe(self, client, channel) -> None:
        return None
