"""Write traces to MCAP with foxglove schemas (foxglove-sdk), deterministically.

The writer is ``foxglove.open_mcap`` on a private ``foxglove.Context`` with explicit log times (simulation
time in ns; ``publish_time`` equals it) and single-threaded chunk compression (``compression_threads=0``),
so the same trace written twice with the same foxglove-sdk gives the same bytes (tested). Metadata records
(the run's manifest, the trial's parameters, the scene, the channel list) are written first, before any
message, so a file cut by a killed run still carries them.
"""

from __future__ import annotations

import json
import math
import queue
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from trocar.errors import MissingExtraError, ValidationError
from trocar.io.mcap._channels import (
    EVENT_COLUMNS,
    EVENTS_TOPIC,
    FRAMES,
    PORT_TOPIC,
    SCENE_VECTORS,
    STATE_SCHEMA_NAME,
    STATE_TOPIC,
    WALLS,
)
from trocar.io.mcap._counts import expected_counts
from trocar.io.mcap._messages import (
    camera_calibration,
    camera_matrix,
    camera_transforms,
    plain,
    port_entity,
    port_transform,
    raw_image,
    right_projection,
    state_schema,
    surface_mesh,
    timestamp,
    vector3,
    wall_entities,
)
from trocar.io.mcap._messages import ns_from_s as _ns

COMPRESSIONS = ("zstd", "lz4", "none")
DEFAULT_CHUNK_SIZE = 1 << 20  # bytes of uncompressed messages per chunk (foxglove-sdk's default)
_LEVELS = {"info": "Info", "warning": "Warning", "error": "Error"}
_QUIET = {
    "tip_valid": (True,),
    "fallback": ("", "none"),
    "safety_state": ("ENABLED",),
    "safety_event": ("", "none"),
    "conservative": (False,),
    "hold": (False,),
    "fixture_mode": ("tracking", "fixed", ""),
}


def require_mcap_extra(module: str, purpose: str):
    """Import ``module`` (foxglove, mcap, mcap_protobuf) or raise one line naming the ``mcap`` extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        dist = {"foxglove": "foxglove-sdk", "mcap": "mcap", "mcap_protobuf": "mcap-protobuf-support"}.get(
            module.split(".")[0], module
        )
        raise MissingExtraError(
            f"{dist} is not installed for {purpose}: pip install 'trocar[mcap]'", extra="mcap"
        ) from exc


class McapSink:
    """An MCAP log of one loop: call :meth:`tick` once per tick with the row of the per-tick table.

    Parameters
    ----------
    path : path-like or None
        The ``.mcap`` file (overwritten); None: no file, the messages go to the sinks of ``context`` only (a
        live view's WebSocket server, :class:`~trocar.io.mcap.LiveView`).
    scene : mapping
        The static scene (``p_port_world``, ``wall_depth_m``, ``wall_moving``, ...; see :mod:`trocar.io.mcap`).
    columns : sequence of str
        The columns of the per-tick table (``t_s`` and the rest; vectors as ``<name>_x/_y/_z``). They fix the
        channels and the ``/state`` schema before the first tick.
    metadata : mapping of str -> mapping, optional
        MCAP metadata records (name -> {key: value}); values that are not strings are written as JSON.
    compression : {"zstd", "lz4", "none"}
    chunk_size : int
        Uncompressed bytes per chunk; a killed writer loses at most the last chunk.
    scene_period_s : float
        ``/scene/rod`` (and a moving ``/scene/wall``) at most once per this period (0: every tick). A 1 kHz loop
        needs no 1 kHz scene: a viewer draws at display rate; the poses and ``/state`` stay at every tick.
    context : foxglove.Context, optional
        Log on this context (and so to every sink it has: the file and, e.g., a WebSocket server) instead of a
        private one.

    Notes
    -----
    :meth:`image` queues a frame for a writer thread (images never encode on the caller's thread); the
    other messages are encoded on the caller's thread (the per-tick cost, ``benchmarks/bench_mcap.py``).
    """

    def __init__(
        self,
        path,
        scene: Mapping[str, Any],
        columns,
        *,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        scene_period_s: float = 0.0,
        context=None,
    ):
        if compression not in COMPRESSIONS:
            raise ValidationError(f"Expected compression in {COMPRESSIONS}, got {compression!r}")
        if not (isinstance(chunk_size, int) and chunk_size >= 1024):
            raise ValidationError(f"Expected chunk_size an int >= 1024 bytes, got {chunk_size!r}")
        if not (isinstance(scene_period_s, (int, float)) and 0.0 <= scene_period_s <= 10.0):
            raise ValidationError(f"Expected scene_period_s in [0, 10] s, got {scene_period_s!r}")
        fg = require_mcap_extra("foxglove", "writing MCAP logs")
        self._m = require_mcap_extra("foxglove.messages", "writing MCAP logs")
        self.path = None if path is None else Path(path)
        self.scene = dict(scene)
        columns = list(columns)
        if "t_s" not in columns:
            raise ValidationError(f"Expected a 't_s' column among the trace's columns, got {columns}")
        self._ctx = fg.Context() if context is None else context
        self._writer = None if self.path is None else self._open(fg, compression, chunk_size)
        self.latched: dict[str, tuple] = {}  # topic -> (channel, message): the newest of a rarely changing topic
        self._last_ns = 0
        self._write_metadata(metadata or {})
        self._open_channels(fg, columns)
        self._last_event: dict[str, Any] = {}
        self._ticks = 0
        self._scene_period_ns = _ns(scene_period_s)
        self._next_scene_ns = -(1 << 62)
        self._build_constant_parts()
        self._images: queue.SimpleQueue | None = None
        self._image_thread: threading.Thread | None = None
        self._image_channels: dict = {}
        self._image_lock = threading.Lock()
        self._image_error: BaseException | None = None
        self._frames = 0
        self._camera_logged = None
        self._cam_tf = None
        self._scene_surface = None
        self.closed = False

    # ------------------------------------------------------------------ opening
    def _open(self, fg, compression: str, chunk_size: int):
        """The MCAP writer on this sink's private context: single-threaded chunk compression (deterministic
        bytes), no profile, the file overwritten."""
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[compression]
        opts = MCAPWriteOptions(compression=comp, chunk_size=int(chunk_size), compression_threads=0, profile="")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return fg.open_mcap(self.path, allow_overwrite=True, context=self._ctx, writer_options=opts)

    def _write_metadata(self, metadata: Mapping[str, Mapping[str, Any]]) -> None:
        """The metadata records, before any message (values that are not strings as sorted JSON)."""
        for name, record in metadata.items() if self._writer is not None else ():
            self._writer.write_metadata(
                str(name),
                {
                    str(k): (v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str))
                    for k, v in record.items()
                },
            )

    def _open_channels(self, fg, columns: list[str]) -> None:
        """The channels the columns call for, in a fixed order (the file's channel ids): a ``/tf`` per tracked
        point, the port, the scene, ``/state`` (the columns that are not vectors) and ``/events``."""
        from foxglove.channels import FrameTransformChannel, LogChannel, SceneUpdateChannel

        present = set(columns)
        self.frames = {f: col for f, col in FRAMES.items() if f"{col}_x" in present}
        vec = {f"{c}_{a}" for c in (*self.frames.values(), *SCENE_VECTORS) for a in "xyz"}
        self.state_columns = [c for c in columns if c not in vec]
        self.event_columns = [c for c in EVENT_COLUMNS if c in present]
        self._tf = {f: FrameTransformChannel(f"/tf/{f}", context=self._ctx) for f in self.frames}
        self._tf_port = FrameTransformChannel(PORT_TOPIC, context=self._ctx)
        self._scene_static = SceneUpdateChannel("/scene/static", context=self._ctx)
        self._scene_wall = SceneUpdateChannel("/scene/wall", context=self._ctx)
        self._scene_rod = SceneUpdateChannel("/scene/rod", context=self._ctx)
        self._walls = {}  # topic -> (point column, normal column, entity suffix, channel)
        for topic, (pcol, ncols, suffix) in WALLS.items():
            ncol = next((c for c in ncols if all(f"{c}_{a}" in present for a in "xyz")), None)
            if ncol is not None and all(f"{pcol}_{a}" in present for a in "xyz"):
                ch = self._scene_wall if topic == "/scene/wall" else SceneUpdateChannel(topic, context=self._ctx)
                self._walls[topic] = (pcol, ncol, suffix, ch)
        self._last_wall: dict[str, tuple] = {}
        self._state = fg.Channel(
            STATE_TOPIC,
            message_encoding="json",
            context=self._ctx,
            schema=fg.Schema(name=STATE_SCHEMA_NAME, encoding="jsonschema", data=state_schema(self.state_columns)),
        )
        self._events = LogChannel(EVENTS_TOPIC, context=self._ctx)
        # True: every tick; False: once; None (the scene does not say): at the first tick and when it changes
        wm = self.scene.get("wall_moving")
        self._wall_moving = None if wm is None else bool(wm)

    def _build_constant_parts(self) -> None:
        """The parts of every message that never change, built once."""
        m = self._m
        self._ident = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        self._tip_size = m.Vector3(x=0.0015, y=0.0015, z=0.0015)
        self._rod_color = m.Color(r=0.8, g=0.8, b=0.85, a=1.0)
        self._tip_colors = {
            "tip": m.Color(r=0.1, g=0.8, b=0.1, a=1.0),
            "tip_measured": m.Color(r=1.0, g=0.55, b=0.0, a=1.0),
            "tip_desired": m.Color(r=0.1, g=0.3, b=1.0, a=1.0),
        }
        port = self.scene.get("p_port_world")
        self._port_point = None if port is None else m.Point3(x=float(port[0]), y=float(port[1]), z=float(port[2]))

    # ------------------------------------------------------------------ messages
    def _stamp(self, ns: int):
        return timestamp(self._m, ns)

    def _v3(self, p):
        return vector3(self._m, p)

    def _static_scene(self, ns: int) -> None:
        m = self._m
        port = self.scene.get("p_port_world")
        ents = []
        if port is not None:
            ents.append(port_entity(m, ns, port))
            self._log_latched(PORT_TOPIC, self._tf_port, port_transform(m, ns, port), ns)
        self._log_latched("/scene/static", self._scene_static, m.SceneUpdate(entities=ents), ns)

    def _log_latched(self, topic: str, channel, msg, ns: int) -> None:
        """Log ``msg`` and keep it as ``topic``'s newest (:meth:`resend`)."""
        self.latched[topic] = (channel, msg)
        channel.log(msg, log_time=ns)

    def resend(self, topic: str, t_s: float | None = None) -> bool:
        """Log ``topic``'s newest latched message again (a live viewer that subscribed late gets the port, the
        wall and the cameras), at ``t_s`` (default: the newest log time); False when there is none."""
        if topic not in self.latched:
            return False
        channel, msg = self.latched[topic]
        channel.log(msg, log_time=self._last_ns if t_s is None else _ns(t_s))
        return True

    def set_scene(self, scene: Mapping[str, Any]) -> None:
        """Replace the static scene (a live loop learns it at connect): the port, the wall's size and depth,
        ``wall_moving``, ``camera``; after the first tick the static scene is logged again."""
        self.scene = dict(scene)
        wm = self.scene.get("wall_moving")
        self._wall_moving = None if wm is None else bool(wm)
        self._build_constant_parts()
        if self._ticks:
            self._static_scene(self._last_ns)

    def _wall_scene(self, ns: int, topic: str, p_wall, n_wall) -> None:
        m = self._m
        if not (np.isfinite(p_wall).all() and np.isfinite(n_wall).all()):
            return
        if self._wall_moving is None:  # the scene does not say: log it when it changed
            key = (*p_wall, *n_wall)
            if self._last_wall.get(topic) == key:
                return
            self._last_wall[topic] = key
        side = float(self.scene.get("wall_size_m", 0.08))
        depth = float(self.scene.get("wall_depth_m", 0.0))
        ents = wall_entities(m, ns, p_wall, n_wall, side, depth, self._walls[topic][2])
        self._log_latched(topic, self._walls[topic][3], m.SceneUpdate(entities=ents), ns)

    def _rod_scene(self, ns: int, poses: dict) -> None:
        m = self._m
        pts = [m.Point3(x=p[0], y=p[1], z=p[2]) for p in (poses.get("wrist"),) if p is not None]
        if self._port_point is not None:
            pts.append(self._port_point)
        if "tip" in poses:
            p = poses["tip"]
            pts.append(m.Point3(x=p[0], y=p[1], z=p[2]))
        stamp = self._stamp(ns)
        ents = [
            m.SceneEntity(
                timestamp=stamp,
                frame_id="world",
                id="rod",
                lines=[
                    m.LinePrimitive(
                        type=m.LinePrimitiveLineType.LineStrip,
                        thickness=float(self.scene.get("rod_diameter_m", 0.00238)),
                        points=pts,
                        color=self._rod_color,
                    )
                ],
            )
        ]
        for frame, color in self._tip_colors.items():
            p = poses.get(frame)
            if p is not None:
                ents.append(
                    m.SceneEntity(
                        timestamp=stamp,
                        frame_id="world",
                        id=frame,
                        spheres=[
                            m.SpherePrimitive(
                                pose=m.Pose(position=m.Vector3(x=p[0], y=p[1], z=p[2]), orientation=self._ident),
                                size=self._tip_size,
                                color=color,
                            )
                        ],
                    )
                )
        self._scene_rod.log(m.SceneUpdate(entities=ents), log_time=ns)

    def _event(self, ns: int, t_s: float, column: str, value: Any) -> None:
        m = self._m
        first = column not in self._last_event
        old = self._last_event.get(column)
        self._last_event[column] = value
        if not first and value == old:
            return
        quiet = value in _QUIET.get(column, ())
        level = getattr(m.LogLevel, "Info" if quiet else _LEVELS[EVENT_COLUMNS[column]])
        text = f"{column} = {value!r} at t = {t_s:.6f} s" + ("" if first else f" (was {old!r})")
        self._events.log(m.Log(timestamp=self._stamp(ns), level=level, message=text, name=column), log_time=ns)

    def tick(self, row: Mapping[str, Any]) -> None:
        """Log one tick: ``row`` maps every column (``t_s`` and the rest) to its value at this tick."""
        t_s = float(row["t_s"])
        ns = _ns(t_s)
        self._last_ns = ns
        m = self._m
        if self._ticks == 0:
            self._static_scene(ns)
        poses = {}
        stamp = self._stamp(ns)
        ident = self._ident
        for frame, col in self.frames.items():
            x, y, z = float(row[col + "_x"]), float(row[col + "_y"]), float(row[col + "_z"])
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                poses[frame] = (x, y, z)
                self._tf[frame].log(
                    m.FrameTransform(
                        timestamp=stamp,
                        parent_frame_id="world",
                        child_frame_id=frame,
                        translation=m.Vector3(x=x, y=y, z=z),
                        rotation=ident,
                    ),
                    log_time=ns,
                )
        if ns >= self._next_scene_ns:  # every tick unless scene_period_s decimates the scene
            self._next_scene_ns = ns + self._scene_period_ns if self._scene_period_ns else -(1 << 62)
            if self._ticks == 0 or self._wall_moving is not False:
                for topic, (pcol, ncol, _, _) in self._walls.items():
                    p_w = [float(row[f"{pcol}_{a}"]) for a in "xyz"]
                    self._wall_scene(ns, topic, p_w, [float(row[f"{ncol}_{a}"]) for a in "xyz"])
            self._rod_scene(ns, poses)
        state = {c: plain(row[c]) for c in self.state_columns}
        self._state.log(json.dumps(state, allow_nan=False).encode(), log_time=ns)
        for c in self.event_columns:
            self._event(ns, t_s, c, plain(row[c]))
        self._ticks += 1

    # ------------------------------------------------------------------ images (off the caller's thread)
    def image(self, t_s: float, camera: str, pixels: np.ndarray, *, K=None) -> None:
        """Queue an 8-bit frame (``H x W`` mono or ``H x W x 3`` RGB) of ``camera`` (``"left"``, ``"right"``) for the
        writer thread: ``/camera/<camera>/image`` (RawImage) and, with ``K`` (3x3 intrinsics, px),
        ``/camera/<camera>/calibration``."""
        if self._image_error is not None:
            raise self._image_error
        if self._images is None:
            self._images = queue.SimpleQueue()
            self._image_thread = threading.Thread(target=self._image_worker, name="mcap-images", daemon=True)
            self._image_thread.start()
        self._images.put(
            (
                float(t_s),
                str(camera),
                np.array(pixels, dtype=np.uint8, copy=True),
                None if K is None else np.asarray(K, dtype=float),
            )
        )

    def _camera_channels(self, cam: str):
        from foxglove.channels import CameraCalibrationChannel, RawImageChannel

        with self._image_lock:
            if cam not in self._image_channels:
                self._image_channels[cam] = (
                    RawImageChannel(f"/camera/{cam}/image", context=self._ctx),
                    CameraCalibrationChannel(f"/camera/{cam}/calibration", context=self._ctx),
                )
            return self._image_channels[cam]

    def _log_image(self, ns: int, cam: str, px: np.ndarray, K, P=None) -> None:
        m = self._m
        img_ch, cal_ch = self._camera_channels(cam)
        h, w = px.shape[:2]
        img_ch.log(raw_image(m, ns, cam, px), log_time=ns)
        if K is not None:
            cal_ch.log(camera_calibration(m, ns, cam, w, h, K, P), log_time=ns)

    def _image_worker(self) -> None:
        try:
            while True:
                item = self._images.get()
                if item is None:
                    return
                t_s, cam, px, K = item
                self._log_image(_ns(t_s), cam, px, K)
        except BaseException as exc:  # noqa: BLE001 - re-raised on the caller's thread
            self._image_error = exc

    # ------------------------------------------------------------------ camera frames of a trace (caller's thread)
    def frame(
        self,
        t_s: float,
        left: np.ndarray | None = None,
        right: np.ndarray | None = None,
        surface_world: np.ndarray | None = None,
        camera: Mapping[str, Any] | None = None,
    ) -> None:
        """Log one camera frame of a trace: the stereo endoscope's images with their calibration (from
        ``scene["camera"]``: ``f_px``, ``cx_px``, ``cy_px``, ``cx_right_px``, ``baseline_m``, ``center_world``,
        ``R_world_cam``) and the tracked surface, a ``(R, C, 3)`` grid of world points, as a triangle mesh.
        ``camera`` (the same keys) overrides the scene's: a live loop's calibration; the camera frames are
        logged again when it changes."""
        ns = _ns(t_s)
        cam = (self.scene.get("camera") or {}) if camera is None else dict(camera)
        key = _camera_key(cam) if cam else None
        if cam and (self._frames == 0 or key != self._camera_logged):
            self._camera_logged = key
            self._camera_frames(ns, cam)
        self._frames += 1
        K = camera_matrix(cam) if cam else None
        for side, px in (("left", left), ("right", right)):
            if px is None:
                continue
            P = right_projection(K, cam) if K is not None and side == "right" else None
            self._log_image(ns, side, np.asarray(px, dtype=np.uint8), K, P)
        if surface_world is not None:
            self._surface(ns, surface_world)

    def _camera_frames(self, ns: int, cam: dict) -> None:
        """``/tf/camera_left`` and ``/tf/camera_right``, once (the endoscope does not move in a trace)."""
        from foxglove.channels import FrameTransformChannel

        left, right = camera_transforms(self._m, ns, cam, self._ident)
        if self._cam_tf is None:
            self._cam_tf = tuple(
                FrameTransformChannel(f"/tf/{c}", context=self._ctx) for c in ("camera_left", "camera_right")
            )
        self._log_latched("/tf/camera_left", self._cam_tf[0], left, ns)
        self._log_latched("/tf/camera_right", self._cam_tf[1], right, ns)

    def surface(self, t_s: float, surface_world) -> None:
        """Log the tracked surface, a ``(R, C, 3)`` grid of world points, as ``/scene/surface`` (a triangle mesh;
        nothing when the grid is smaller than 2 x 2 or not finite)."""
        self._surface(_ns(t_s), surface_world)

    def _surface(self, ns: int, surface_world) -> None:
        """``/scene/surface``: the tracked surface's mesh when the grid is at least 2 x 2 and finite."""
        g = np.asarray(surface_world, dtype=float)
        if g.ndim == 3 and g.shape[0] >= 2 and g.shape[1] >= 2 and np.isfinite(g).all():
            if self._scene_surface is None:
                from foxglove.channels import SceneUpdateChannel

                self._scene_surface = SceneUpdateChannel("/scene/surface", context=self._ctx)
            self._scene_surface.log(surface_mesh(self._m, ns, g, self._ident), log_time=ns)

    def close(self) -> None:
        """Finish the file (summary, footer); waits for the queued images. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            if self._image_thread is not None:
                self._images.put(None)
                self._image_thread.join()
        finally:
            if self._writer is not None:
                self._writer.close()
        if self._image_error is not None:
            raise self._image_error

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_trace_mcap(
    path,
    trace,
    *,
    metadata: Mapping[str, Mapping[str, Any]] | None = None,
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> dict[str, int]:
    """Write a whole :class:`~trocar.runner.Trace` to ``path`` as MCAP; return the message count per topic.

    The same trace, metadata and options give the same bytes with the same foxglove-sdk (``trocar export``
    rebuilds a run's files byte for byte). For ``trocar live``: build a ``Trace`` from the per-tick table, or
    attach a :class:`McapSink` to the loop.
    """
    cols = trace.columns
    names = list(cols)
    meta = dict(metadata or {})
    meta.setdefault("trocar.scene", {"scene": trace.scene})
    frames = getattr(trace, "frames", None)
    with McapSink(path, trace.scene, names, metadata=meta, compression=compression, chunk_size=chunk_size) as sink:
        lists = {k: v.tolist() for k, v in cols.items()}  # python scalars: one conversion per column, not per cell
        f_ns = [_ns(t) for t in frames["t_s"]] if frames is not None else []
        j = 0

        def emit_frame(j):
            sink.frame(
                float(frames["t_s"][j]),
                frames.get("left", [None] * (j + 1))[j],
                frames.get("right", [None] * (j + 1))[j],
                frames["surface_world"][j] if "surface_world" in frames else None,
            )

        for i in range(len(trace)):
            t_ns = _ns(lists["t_s"][i])
            while j < len(f_ns) and f_ns[j] <= t_ns:  # frames interleaved with the ticks in time order
                emit_frame(j)
                j += 1
            sink.tick({k: lists[k][i] for k in names})
        while j < len(f_ns):
            emit_frame(j)
            j += 1
    return expected_counts(trace)


def _camera_key(cam: Mapping[str, Any]) -> tuple:
    """The values of a camera calibration that place its frames (to see whether it changed)."""
    keys = ("f_px", "cx_px", "cy_px", "cx_right_px", "baseline_m", "center_world", "R_world_cam")
    return tuple(tuple(np.ravel(np.asarray(cam[k], dtype=float)).tolist()) for k in keys if cam.get(k) is not None)
