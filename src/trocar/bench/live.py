"""``trocar live``: the flexion controllers of Beasley & Howe on the wall clock, against a live tracker and a robot.

The loop is the block diagram of the in-process flexion bench (Fig. 3) without the bench: the tip
controller (:class:`~trocar.control.TipController` of the chosen variant, Flex-Track by default), the
forbidden-region wall (:class:`~trocar.control.ForbiddenRegionSystem`) in front of it and the safety
monitor (:class:`~trocar.control.SafetyMonitor`) behind it, run by
:class:`~trocar.system.RealTimeExecutor`::

    sample (ExternalSource: one LiveSample per tip update) --p_master_world--> fixture
    fixture --p_tip_adjusted_world--> controller <--tip, tangents, wrist, sample times-- sample
    controller --p_wrist_desired_world--> safety <--measured wrist, its time-- sample
    safety --state, setpoint--> command (sink: robot.servo_cp)
    sample, fixture, controller, safety --> record (sink: the per-tick table)
    heartbeat (periodic): the executor's tick, at which the watchdogs and the status line run

With ``wall="tracked"`` the fixture is :class:`~trocar.control.TrackedSurfaceSystem`, the wall beneath the
stereo-tracked surface (:class:`SurfaceFeed`: IMAGE pairs over the wire or :class:`OpenCVStereoCamera`
-> :class:`~trocar.perception.SurfaceTrackerSystem` -> the patch near the desired tip, carried by the next
``LiveSample``); the surface update runs after the tip's update of the same poller callback.

I/O edge (this module): the tracker's OpenIGTLink client is read by the executor's poller as soon as
a message arrives; each new tip sample (valid or not) becomes one :class:`LiveSample`
(the latest master, wrist tangent, true tip and the robot's ``measured_cp`` beside it) injected into
``sample``, so the outer loop runs once per tracker update, not at the next tick.

Safety rules (the safety monitor's and the controller's, as documented in :mod:`trocar.control`):

- a stale or invalid tip sample: the controller's Track -> Calculate (and Flex -> Straight) fallback
  (``fallback = "tip_invalid"`` in the table);
- a wrist sample (the robot's ``measured_cp``) older than the watchdog (30 ms): HOLD (the setpoint stays);
- a tracking-error FAULT of the monitor: the robot is disabled and the run ends (exit 3), unless
  ``interactive``, where Enter acknowledges the fault and re-enables (as the dVRK's console);
- a lost tracker (connection closed, or no message for ``tracker_timeout_s``), a lost robot (its own
  FAULT: :mod:`trocar.bench`), SIGINT / SIGTERM: the robot is disabled (hold; torque off for a
  Dynamixel chain) and the run directory says why.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trocar.bench._devices import DEVICES
from trocar.errors import ValidationError
from trocar.geometry import (
    check_positive,
    check_transform,
    check_unit_vector,
    check_vector,
)
from trocar.system import EVENT, ExternalSource, LeafSystem, NoOutputs, Record
from trocar.system._robot_values import OperatingState, RobotError

__all__ = [
    "DEFAULT_DEVICES",
    "EXIT_FAULT",
    "EXIT_OK",
    "LiveGeometry",
    "LiveLoop",
    "LiveOptions",
    "LiveSample",
    "OpenCVStereoCamera",
    "RateLimitedLog",
    "StereoCalibration",
    "SurfaceFeed",
    "load_registration",
    "parse_camera",
]

EXIT_OK, EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM = 0, 3, 130, 143

#: The devices of ``trocar bench-sim`` (one table, :mod:`trocar.bench._devices`).
DEFAULT_DEVICES = DEVICES


class RateLimitedLog(logging.Filter):
    """Lets the first ``first`` records of each kind through, then one in ``every``: a sustained flood of
    malformed messages (each one logged by the OpenIGTLink transport) must not cost the loop its time.
    Everything stays counted in the endpoints' ``stats``."""

    def __init__(self, first: int = 5, every: int = 1000):
        super().__init__()
        self.first, self.every = int(first), int(every)
        self.seen: dict[str, int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        kind = str(record.args[0]) if isinstance(record.args, tuple) and record.args else record.getMessage()[:40]
        n = self.seen.get(kind, 0) + 1
        self.seen[kind] = n
        if n == self.first + 1:
            record.msg = record.msg + " (further ones: one in %d is logged, all are counted)"
            record.args = tuple(record.args) + (self.every,)
            return True
        return n <= self.first or n % self.every == 0


def load_registration(path) -> np.ndarray:
    """``T_world_tracker`` (4x4, translation in metres) from a ``.npy``, a JSON list of 4 rows (or
    ``{"T_world_tracker": ...}``) or a text file of 4 rows of 4 numbers."""
    p = Path(path)
    if not p.is_file():
        raise ValidationError(f"Expected --registration to be an existing file with a 4x4 transform, got {str(p)!r}")
    try:
        if p.suffix == ".npy":
            T = np.load(p)
        elif p.suffix == ".json":
            data = json.loads(p.read_text())
            T = np.asarray(data["T_world_tracker"] if isinstance(data, dict) else data, dtype=float)
        else:
            T = np.loadtxt(p, delimiter="," if p.suffix == ".csv" else None)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValidationError(f"Expected --registration {str(p)!r} to hold a 4x4 transform, got: {exc}") from None
    return check_transform(T, f"--registration {p.name}", atol=1e-5)


@dataclass(frozen=True)
class LiveGeometry:
    """What the controller knows of the bench (m, world frame): the port, the wall, the rod.

    From ``trocar bench-sim``'s ``BenchSimInfo`` (:meth:`from_info`) or from a JSON file of the same
    keys for a real bench (``--geometry FILE``): ``port_mm``, ``surface_center_mm``,
    ``surface_normal_out``, ``wall_depth_mm``, ``rod_length_mm``, ``EI_n_m2``, ``tracker_rate_hz``,
    optionally ``wrist_initial_mm`` -- all in the tracker frame, mapped into the world by ``T_world_tracker``.
    """

    p_port_world: np.ndarray
    surface_center_world: np.ndarray
    normal_out_world: np.ndarray
    wall_depth_m: float
    rod_length_m: float
    EI_n_m2: float
    tracker_rate_hz: float
    p_wrist_initial_world: np.ndarray | None = None

    @classmethod
    def from_info(cls, info: dict, T_world_tracker=None, what: str = "BenchSimInfo") -> LiveGeometry:
        T = np.eye(4) if T_world_tracker is None else np.asarray(T_world_tracker, dtype=float)
        R, t = T[:3, :3], T[:3, 3]

        def point(key):
            return R @ (check_vector(_get(info, key, what), f"{what} {key}") * 1e-3) + t

        try:
            n = R @ check_unit_vector(_get(info, "surface_normal_out", what), f"{what} surface_normal_out", atol=1e-4)
            wrist = info.get("wrist_initial_mm")
            return cls(
                point("port_mm"),
                point("surface_center_mm"),
                n,
                check_positive(_get(info, "wall_depth_mm", what), f"{what} wall_depth_mm") * 1e-3,
                check_positive(_get(info, "rod_length_mm", what), f"{what} rod_length_mm") * 1e-3,
                check_positive(_get(info, "EI_n_m2", what), f"{what} EI_n_m2"),
                check_positive(_get(info, "tracker_rate_hz", what), f"{what} tracker_rate_hz"),
                None if wrist is None else point("wrist_initial_mm"),
            )
        except (TypeError, AttributeError) as exc:
            raise ValidationError(f"Expected {what} to be a JSON object of the bench's geometry, got: {exc}") from None

    @classmethod
    def from_file(cls, path, T_world_tracker=None) -> LiveGeometry:
        p = Path(path)
        try:
            info = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise ValidationError(
                f"Expected --geometry {str(p)!r} to be a JSON file of the bench's geometry, got: {exc}"
            ) from None
        return cls.from_info(info, T_world_tracker, f"--geometry {p.name}")

    def depth_beyond_wall_m(self, p_world) -> float:
        """How far ``p_world`` is beyond the wall (> 0 inside the forbidden region)."""
        return float(-(np.asarray(p_world) - self.surface_center_world) @ self.normal_out_world) - self.wall_depth_m

    def scene(self) -> dict:
        p_wall = self.surface_center_world - self.wall_depth_m * self.normal_out_world
        return {
            "p_port_world": self.p_port_world.tolist(),
            "surface_center_world": self.surface_center_world.tolist(),
            "normal_out_world": self.normal_out_world.tolist(),
            "wall_depth_m": self.wall_depth_m,
            "p_wall_world": p_wall.tolist(),
            "rod_length_m": self.rod_length_m,
            "EI_n_m2": self.EI_n_m2,
            "rate_hz": self.tracker_rate_hz,
        }


def _get(info: dict, key: str, what: str):
    if key not in info:
        raise ValidationError(f"Expected {what} to give {key!r}, got the keys {sorted(info)}")
    return info[key]


# ---------------------------------------------------------------------- --wall tracked: the stereo surface


def _empty_patch():
    from trocar.control import SurfacePatch

    empty = np.zeros((0, 3))
    empty.flags.writeable = False
    return SurfacePatch(-math.inf, empty, 0.0, True)


@dataclass(frozen=True)
class StereoCalibration:
    """The rectified stereo pair's intrinsics and the left camera's pose in the world (m).

    From bench-sim's ``CameraCalibration`` STRING or a ``--camera-calibration`` JSON file of the same keys
    (:meth:`from_json`): ``f_px``, ``cx_px``, ``cy_px``, ``cx_right_px`` (optional, default ``cx_px``),
    ``baseline_mm``, ``width``, ``height`` (one image, px), ``T_tracker_left_camera_mm`` (4x4, the left
    camera's pose in the tracker frame, columns = camera axes, z along the view) and optionally
    ``working_distance_mm`` (the nominal distance to the surface; default 100). Convention: the right
    camera at +baseline along the left camera's x; disparity = right column - left column.
    """

    camera: Any
    T_world_camera: np.ndarray
    working_distance_m: float = 0.10

    @classmethod
    def from_json(cls, data: dict, T_world_tracker=None, what: str = "CameraCalibration") -> StereoCalibration:
        from trocar.perception import StereoCamera

        if not isinstance(data, dict):
            raise ValidationError(f"Expected {what} to be a JSON object, got {type(data).__name__}")
        try:
            cam = StereoCamera(
                f_px=check_positive(_get(data, "f_px", what), f"{what} f_px"),
                cx_px=float(_get(data, "cx_px", what)),
                cy_px=float(_get(data, "cy_px", what)),
                baseline_m=1e-3 * check_positive(_get(data, "baseline_mm", what), f"{what} baseline_mm"),
                width=int(_get(data, "width", what)),
                height=int(_get(data, "height", what)),
                cx_right_px=None if data.get("cx_right_px") is None else float(data["cx_right_px"]),
            )
            T = check_transform(
                np.asarray(_get(data, "T_tracker_left_camera_mm", what), dtype=float),
                f"{what} T_tracker_left_camera_mm",
                atol=1e-5,
            )
            wd = 1e-3 * check_positive(data.get("working_distance_mm", 100.0), f"{what} working_distance_mm")
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ValidationError):
                raise
            raise ValidationError(f"Expected {what} to hold a stereo calibration, got: {exc}") from None
        return cls(cam, cls._world_pose(T, T_world_tracker), wd)

    @staticmethod
    def _world_pose(T_tracker_camera_mm, T_world_tracker=None) -> np.ndarray:
        T = np.array(T_tracker_camera_mm, dtype=float)
        T[:3, 3] *= 1e-3
        return (np.eye(4) if T_world_tracker is None else np.asarray(T_world_tracker, float)) @ T

    @classmethod
    def from_file(cls, path, T_world_tracker=None) -> StereoCalibration:
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise ValidationError(
                f"Expected --camera-calibration {str(p)!r} to be a JSON file of the stereo calibration, got: {exc}"
            ) from None
        return cls.from_json(data, T_world_tracker, f"--camera-calibration {p.name}")

    def with_pose_mm(self, T_tracker_camera_mm, T_world_tracker=None) -> StereoCalibration:
        return StereoCalibration(
            self.camera, self._world_pose(T_tracker_camera_mm, T_world_tracker), self.working_distance_m
        )

    def make_tracker(self):
        """The surface tracker of the image-guided bench (``trocar.sim.image_guided.scene``): a square ROI of
        +-26 mm at the working distance, 6 x 6 control points, disparity within +-8 px of the nominal, 2 levels."""
        from trocar.perception import SurfaceTracker
        from trocar.sim.image_guided.scene import _tracking_roi

        cam = self.camera
        roi = _tracking_roi(cam, self.working_distance_m)
        d_nom = -cam.f_px * cam.baseline_m / self.working_distance_m
        return SurfaceTracker(roi, knots=(6, 6), disparity_range=(d_nom - 8.0, d_nom + 8.0), levels=2)

    def points_near(
        self, disparity_roi_px: np.ndarray, roi, p_world, half_width_m: float = 0.005, count: int = 5
    ) -> np.ndarray:
        """Tracked points (N x 3, m, world) on a ``count x count`` pixel grid spanning ``+-half_width_m`` around
        ``p_world``'s image (clipped to the ROI; NaN disparities dropped), as the image-guided bench's patch."""
        cam = self.camera
        R, c = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        pc = (np.asarray(p_world, float) - c) @ R
        zc = max(float(pc[2]), 1e-3)
        x0, y0, w, h = roi
        du = cam.f_px * half_width_m / zc
        off = np.linspace(-du, du, count)
        us = np.unique(np.clip(np.rint(cam.cx_px + cam.f_px * pc[0] / zc + off), x0, x0 + w - 1)).astype(int)
        vs = np.unique(np.clip(np.rint(cam.cy_px + cam.f_px * pc[1] / zc + off), y0, y0 + h - 1)).astype(int)
        V, U = np.meshgrid(vs, us, indexing="ij")
        d = np.asarray(disparity_roi_px)[V - y0, U - x0]
        ok = np.isfinite(d)
        if not ok.any():
            return np.zeros((0, 3))
        pts = cam.points_from_disparity(d[ok], U[ok].astype(float), V[ok].astype(float)).reshape(-1, 3)
        return pts @ R.T + c


class SurfaceFeed:
    """Stereo frames in, the tracked surface patch near the desired tip out (``--wall tracked``).

    Frames arrive as LeftImage / RightImage IMAGE pairs (matched by timestamp, or ``FrameNumber``) or from
    :class:`OpenCVStereoCamera`; the newest complete pair is tracked by :class:`~trocar.perception.SurfaceTrackerSystem`
    (Hager et al. IV-B) when :meth:`update` is called -- at most one update per call, older pairs are
    dropped and counted (the tracker keeps up with the newest frame rather than queueing). The patch is the
    tracker's disparity near ``p_master_world``, triangulated and mapped to the world by the calibration.
    """

    def __init__(self, calibration: StereoCalibration | None = None, T_world_tracker=None):
        import trocar.sim.image_guided.scene  # noqa: F401 - imported now: the tracker is made when the calibration arrives, inside the loop

        self.T_world_tracker = T_world_tracker
        self.calibration = None
        self.system = None
        self.counts = {
            "left": 0,
            "right": 0,
            "pairs": 0,
            "pairs_dropped": 0,
            "unmatched": 0,
            "updates": 0,
            "lost": 0,
            "bad_image": 0,
            "calibrations": 0,
        }
        self.update_ms: list[float] = []
        self._half: dict[str, dict] = {"left": {}, "right": {}}
        self._pair = None  # (t_capture_s, left, right), newest complete
        self.patch = _empty_patch()
        self._last = None
        if calibration is not None:
            self.set_calibration(calibration)

    def set_calibration(self, calibration: StereoCalibration) -> None:
        from trocar.perception import SurfaceTrackerSystem

        if self.calibration is not None and self.calibration.camera == calibration.camera:
            self.calibration = calibration  # a new pose only: the tracker goes on
            return
        self.calibration = calibration
        self.system = SurfaceTrackerSystem(calibration.make_tracker())
        self.counts["calibrations"] += 1

    def set_pose_mm(self, T_tracker_camera_mm) -> None:
        if self.calibration is not None:
            self.calibration = self.calibration.with_pose_mm(T_tracker_camera_mm, self.T_world_tracker)

    def offer(self, side: str, key, t_capture_s: float, pixels) -> None:
        """One image of a pair: ``side`` "left"/"right", ``key`` what pairs them (timestamp or frame number)."""
        a = np.asarray(pixels)
        if a.ndim == 4:  # (k, j, i, components) of an IMAGE
            a = a[0]
        if a.ndim == 3:
            a = a[..., 0] if a.shape[-1] == 1 else a.mean(axis=-1)
        if a.ndim != 2 or not math.isfinite(t_capture_s):
            self.counts["bad_image"] += 1
            return
        a = np.array(
            a, order="C"
        )  # a copy: IMAGE pixels are a read-only view of the received body (and one kernel layout)
        self.counts[side] += 1
        other = self._half["right" if side == "left" else "left"]
        if key in other:
            t_o, b = other.pop(key)
            left, right = (a, b) if side == "left" else (b, a)
            if self._pair is not None:
                self.counts["pairs_dropped"] += 1
            self._pair = (min(t_capture_s, t_o), left, right)
            self.counts["pairs"] += 1
            # halves left over from before a matched pair will not be matched now
            self.counts["unmatched"] += len(other) + len(self._half[side])
            other.clear()
            self._half[side].clear()
        else:
            mine = self._half[side]
            if len(mine) >= 4:  # never matched: keep the newest few
                mine.pop(next(iter(mine)))
                self.counts["unmatched"] += 1
            mine[key] = (t_capture_s, a)

    def pending(self) -> bool:
        return self._pair is not None and self.system is not None

    def update(self, p_master_world, t: float = 0.0):
        """Track the newest pair (if any), then the patch near ``p_master_world``; returns the patch (held)."""
        from trocar.control import SurfacePatch
        from trocar.perception import StereoPair, TrackerInputs

        if self.pending():
            t_cap, left, right = self._pair
            self._pair = None
            if left.shape != right.shape or left.shape != (
                self.calibration.camera.height,
                self.calibration.camera.width,
            ):
                self.counts["bad_image"] += 1
                return self.patch
            t0 = time.perf_counter()
            try:
                out = self.system.step(t, TrackerInputs(StereoPair(t_cap, left, right)))
            except ValidationError:
                self.counts["bad_image"] += 1
                return self.patch
            self.update_ms.append(1e3 * (time.perf_counter() - t0))
            self.counts["updates"] += 1
            self.counts["lost"] += int(out.lost)
            self._last = out
        if self._last is not None and p_master_world is not None and np.isfinite(p_master_world).all():
            out = self._last
            if out.t_capture_s > self.patch.t_capture_s:
                pts = self.calibration.points_near(out.disparity_px, self.system.tracker.roi, p_master_world)
                pts.flags.writeable = False
                self.patch = SurfacePatch(float(out.t_capture_s), pts, float(out.confidence), bool(out.lost))
        return self.patch

    def stats(self) -> dict:
        ms = np.array(self.update_ms)
        return dict(
            self.counts,
            update_ms={
                "median": float(np.median(ms)) if ms.size else None,
                "p99": float(np.percentile(ms, 99)) if ms.size else None,
                "max": float(ms.max()) if ms.size else None,
            },
        )


class OpenCVStereoCamera:
    """A side-by-side stereo camera through OpenCV (``--camera opencv:INDEX``): each frame (H x 2W) is split
    into the left and right halves, converted to grey, stamped with its grab time (monotonic s). A thread
    reads the camera (``VideoCapture.read`` blocks for a frame) and keeps the newest; :meth:`take` hands it
    over (None: nothing new). The frames must be rectified already (the calibration's convention)."""

    def __init__(self, index: int):
        import threading

        from trocar._optional import require

        cv2 = require("cv2", "trocar live --camera opencv:INDEX")
        self.cv2 = cv2
        self.index = int(index)
        self.cap = cv2.VideoCapture(self.index)
        if not self.cap.isOpened():
            raise ValidationError(
                f"Expected --camera opencv:{self.index} to be an OpenCV camera that opens, got none at index {self.index}"
            )
        self.frames = 0
        self.failed = 0
        self._lock = threading.Lock()
        self._newest = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="opencv-stereo", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            ok, frame = self.cap.read()
            t = time.monotonic()
            if not ok or frame is None:
                self.failed += 1
                self._stop.wait(0.01)
                continue
            f = np.asarray(frame)
            grey = self.cv2.cvtColor(f, self.cv2.COLOR_BGR2GRAY) if f.ndim == 3 else f
            w = grey.shape[1] // 2
            with self._lock:
                self.frames += 1
                self._newest = (t, self.frames, grey[:, :w].copy(), grey[:, w : 2 * w].copy())

    def take(self):
        with self._lock:
            out, self._newest = self._newest, None
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.cap.release()


def parse_camera(spec: str) -> int:
    """``opencv:INDEX`` -> INDEX."""
    kind, _, idx = str(spec).partition(":")
    if kind != "opencv" or not idx.isdigit():
        raise ValidationError(f"Expected --camera opencv:INDEX (INDEX a non-negative integer), got {spec!r}")
    return int(idx)


_NAN3 = np.full(3, np.nan)
_NAN3.flags.writeable = False


@dataclass(frozen=True)
class LiveSample(Record):
    """One outer-loop input (m, world; times s on the executor's clock; ``-inf``: never).

    ``p_tip_world`` / ``tip_direction_world`` are None for an invalid tip sample (the controller then
    falls back); ``p_wrist_world`` is the robot's last valid ``measured_cp`` with its time
    ``t_wrist_s`` (its age is the watchdog's business); ``p_master_world`` the last valid master (the
    desired tip); ``t_rx_s`` when the tip message arrived.
    """

    t_rx_s: float
    p_tip_world: np.ndarray | None
    tip_direction_world: np.ndarray | None
    t_tip_s: float
    tip_status: str
    p_wrist_world: np.ndarray
    t_wrist_s: float
    wrist_direction_world: np.ndarray | None
    p_master_world: np.ndarray
    p_tip_true_world: np.ndarray
    sample_times_s: tuple = ()
    surface: Any = None  # --wall tracked: the latest tracked SurfacePatch near the desired tip

    @classmethod
    def none(cls, p_wrist_world, p_master_world) -> LiveSample:
        return cls(
            -math.inf,
            None,
            None,
            -math.inf,
            "NONE",
            np.asarray(p_wrist_world, float),
            -math.inf,
            None,
            np.asarray(p_master_world, float),
            _NAN3,
            (-math.inf,),
            _empty_patch(),
        )


@dataclass(frozen=True)
class _CommandInputs(Record):
    state: Any
    p_wrist_setpoint_world: np.ndarray
    event: str
    message: str


@dataclass(frozen=True)
class _RecordInputs(Record):
    sample: LiveSample
    region: Any
    control: Any
    safety: Any


@dataclass(frozen=True)
class _Beat(Record):
    n: int


class _Heartbeat(LeafSystem):
    """The executor's periodic tick (the watchdogs and the status line run after each)."""

    Inputs = None
    Outputs = _Beat

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)
        self.n = 0

    def reset(self) -> None:
        self.n = 0

    def initial_output(self) -> _Beat:
        return _Beat(0)

    def step(self, t: float, inputs=None) -> _Beat:
        self.n += 1
        return _Beat(self.n)


class _CommandSink(LeafSystem):
    """Sends the safety monitor's setpoint to the robot (``servo_cp``); a FAULT goes to the loop."""

    Inputs = _CommandInputs
    Outputs = NoOutputs
    rate_hz = EVENT

    def __init__(self, loop: LiveLoop):
        self.loop = loop

    def reset(self) -> None:
        pass

    def initial_output(self):
        return NoOutputs()

    def step(self, t: float, inputs: _CommandInputs):
        self.loop._command(t, inputs)
        return NoOutputs()


class _RecordSink(LeafSystem):
    """Appends one row per outer-loop update to the loop's table."""

    Inputs = _RecordInputs
    Outputs = NoOutputs
    rate_hz = EVENT

    def __init__(self, loop: LiveLoop):
        self.loop = loop

    def reset(self) -> None:
        pass

    def initial_output(self):
        return NoOutputs()

    def step(self, t: float, inputs: _RecordInputs):
        self.loop._record(t, inputs)
        return NoOutputs()


@dataclass
class LiveOptions:
    """What ``trocar live`` runs (see the CLI's help for each)."""

    controller: str = "flex_track"
    duration_s: float = 60.0
    devices: dict = field(default_factory=lambda: dict(DEFAULT_DEVICES))
    T_world_tracker: np.ndarray | None = None
    watchdog_s: float = 0.030
    tracking_error_limit_m: float = 0.010
    tracker_timeout_s: float = 0.1
    connect_timeout_s: float = 3.0
    heartbeat_hz: float = 100.0  # the watchdogs and the status line; the outer loop itself runs on each tracker sample
    max_wrist_step_m: float = 5e-3  # per tracker update, as the in-process flexion bench (docs/flexion-study.md)
    gain: float = 1.0
    interactive: bool = False
    status: bool = True
    status_period_s: float = 1.0
    executor: dict = field(default_factory=dict)
    wall: str = "known"  # or "tracked": the forbidden region beneath the stereo-tracked surface
    camera_calibration: StereoCalibration | None = None  # --wall tracked without bench-sim's CameraCalibration
    camera: Any = None  # an OpenCVStereoCamera (or anything with take() -> (t_monotonic_s, n, left, right) | None)
    conservative_margin_m: float = 0.005  # the image-guided bench's defaults (docs/image-guided.md)
    max_surface_age_s: float = 0.1


class LiveLoop:
    """The live run: tracker in, controller diagram, robot out (see the module docstring).

    Parameters
    ----------
    tracker : IgtlClient
        Connected (or connecting) to the tracker's server; pumped by the executor (no thread).
    robot : trocar.system.Robot
        Enabled and homed by :meth:`run`.
    geometry : LiveGeometry
    options : LiveOptions
    master : IgtlClient, optional
        Another server for the master (default: the tracker's connection carries it).
    publisher : IgtlScenePublisher, optional
        The scene to 3D Slicer.
    """

    def __init__(
        self,
        tracker,
        robot,
        geometry: LiveGeometry,
        options: LiveOptions | None = None,
        *,
        master=None,
        publisher=None,
        stream=None,
    ):
        from trocar.control import ForbiddenRegionSystem
        from trocar.control.flexion import VARIANTS, controller_for_variant
        from trocar.control.forbidden_region import ForbiddenRegionFixture
        from trocar.control.safety import SafetyMonitor
        from trocar.io.igtl._tracker import IgtlTrackerSource
        from trocar.system import DiagramBuilder, RealTimeExecutor

        options = LiveOptions() if options is None else options
        if options.wall not in ("known", "tracked"):
            raise ValidationError(f"Expected --wall in ('known', 'tracked'), got {options.wall!r}")
        if options.controller not in VARIANTS:
            raise ValidationError(f"Expected --controller in {tuple(VARIANTS)}, got {options.controller!r}")
        self.tracker, self.robot, self.geo, self.options = tracker, robot, geometry, options
        self.master = master
        self.publisher = publisher
        self.stream = stream if stream is not None else sys.stderr
        dev = options.devices
        T = options.T_world_tracker
        mk = lambda name, client: IgtlTrackerSource("igtl://x:1", dev[name], T_world_tracker=T, client=client)
        self._sources = {k: mk(k, tracker) for k in ("tip", "wrist_sensor", "truth")}
        self._sources["master"] = mk("master", master if master is not None else tracker)
        p_w0 = geometry.p_wrist_initial_world if geometry.p_wrist_initial_world is not None else geometry.p_port_world
        self.fixture = ForbiddenRegionFixture.below_surface(
            geometry.surface_center_world, geometry.normal_out_world, geometry.wall_depth_m
        )
        b = DiagramBuilder()
        b.add("sample", ExternalSource(LiveSample.none(p_w0, geometry.surface_center_world)))
        self.surface_feed = None
        if options.wall == "tracked":
            from trocar.control import TrackedSurfaceSystem
            from trocar.control.tracked_surface import TrackedSurfaceFixture

            self.surface_feed = SurfaceFeed(options.camera_calibration, T)
            tracked = TrackedSurfaceFixture(
                geometry.surface_center_world,
                geometry.normal_out_world,
                depth_m=geometry.wall_depth_m,
                conservative_margin_m=options.conservative_margin_m,
                max_age_s=options.max_surface_age_s,
            )
            b.add("fixture", TrackedSurfaceSystem(tracked))
            b.connect("sample.surface", "fixture.surface")
        else:
            b.add("fixture", ForbiddenRegionSystem(self.fixture))
        b.add(
            "controller",
            controller_for_variant(
                options.controller,
                geometry.rod_length_m,
                geometry.EI_n_m2,
                gain=options.gain,
                max_wrist_step_m=options.max_wrist_step_m,
                max_sample_age_s=options.watchdog_s,
            ),
        )
        b.add(
            "safety",
            SafetyMonitor(
                p_w0,
                max_sample_age_s=options.watchdog_s,
                tracking_error_limit_m=options.tracking_error_limit_m,
                max_speed_m_s=options.max_wrist_step_m * geometry.tracker_rate_hz * 1.5,
            ),
        )
        b.add("command", _CommandSink(self))
        b.add("record", _RecordSink(self))
        b.add("heartbeat", _Heartbeat(options.heartbeat_hz))
        b.connect("sample.p_master_world", "fixture.p_tip_desired_world")
        b.connect("fixture.p_tip_adjusted_world", "controller.p_tip_desired_world")
        b.connect("sample.p_wrist_world", "controller.p_wrist_world")
        b.connect("sample.wrist_direction_world", "controller.wrist_direction_world")
        b.fix_input("controller.p_port_world", geometry.p_port_world)
        b.connect("sample.p_tip_world", "controller.p_tip_measured_world")
        b.connect("sample.tip_direction_world", "controller.tip_direction_world")
        b.connect("sample.t_wrist_s", "controller.t_wrist_sample_s")
        b.connect("sample.t_tip_s", "controller.t_tip_sample_s")
        b.connect("controller.p_wrist_desired_world", "safety.p_wrist_requested_world")
        b.connect("sample.p_wrist_world", "safety.p_wrist_measured_world")
        b.connect("sample.sample_times_s", "safety.sample_times_s")
        b.connect("safety", "command")
        b.connect("sample", "record.sample")
        b.connect("fixture", "record.region")
        b.connect("controller", "record.control")
        b.connect("safety", "record.safety")
        self.diagram = b.build()
        self.executor = RealTimeExecutor(self.diagram, **options.executor)
        # read the moment a message arrives; also every 5 ms, readable or not (reconnection, dead peers). Only the
        # poller pumps the tracker's client: a pump elsewhere would read messages the select then never sees
        self.executor.add_poller(self._fds, self._on_ready, every_s=0.005)
        self.rows: list[tuple] = []
        self.fallbacks: dict[str, int] = {}
        self.safety_events: dict[str, int] = {}
        self.latency_ms: list[float] = []
        self.reason: str | None = None
        self.exit_code = EXIT_OK
        self.fault_t_monotonic_s: float | None = None
        self.fault_acknowledged = 0
        self.last_fault_reason: str | None = None
        self.publish_errors = 0
        self.servo_sent = 0
        self.servo_failed = 0
        self._latest: dict[str, Any] = {}
        self._last_tracker_rx = None
        self._last_tip_rx = None
        self._last_wrist = None  # (p, t) of the robot's last valid measured_cp, executor clock
        self._awaiting_ack = False
        self._next_status = 0.0
        self._t_tip_last_injected = -math.inf
        self.conservative_updates = 0
        self.tips_superseded = 0
        self.conservative_exits = 0
        self._was_conservative = None

    # ------------------------------------------------------------------ clock
    def _exec_time(self, t_monotonic_s: float) -> float:
        return self.executor.to_time(int(round(t_monotonic_s * 1e9)))

    # ------------------------------------------------------------------ input
    def _clients(self):
        return [self.tracker] + ([self.master] if self.master is not None else [])

    def _fds(self):
        fds = []
        for c in self._clients():
            fds.extend(key.fd for key in c._sel.get_map().values())  # its sockets and its wake-up pair
        return fds

    def _robot_wrist(self) -> tuple[np.ndarray, float]:
        m = self.robot.measured_cp()
        if m.valid:
            self._last_wrist = (np.array(m.p_world), self._exec_time(m.t_s))
        if self._last_wrist is None:
            return _NAN3, -math.inf
        return self._last_wrist

    def _on_ready(self, t: float) -> None:
        new_tip = False
        info_device = self.options.devices["info"]
        dev = self.options.devices
        images = {dev.get("left_image", "LeftImage"): "left", dev.get("right_image", "RightImage"): "right"}
        feed = self.surface_feed
        for c in self._clients():
            c.pump(0.0)
            keys = (
                ("master",)
                if c is self.master
                else (("tip", "wrist_sensor", "truth") + (() if self.master is not None else ("master",)))
            )
            by_device = {self._sources[k].device: k for k in keys}
            for rec in c.drain():
                self._last_tracker_rx = t
                name = rec.message.device_name
                key = by_device.get(name)
                if key is None:
                    if name == info_device:
                        self._latest["info"] = rec.message.content
                    elif feed is not None and c is self.tracker:
                        self._surface_message(rec, images)
                    continue
                s = self._sources[key].sample_from(rec)
                if s is None:  # another type, or units refused (counted by the source)
                    continue
                if key == "tip":
                    if new_tip:  # the previous tip of this burst gets its own update (with what came after it) ...
                        prev = self._latest["tip"]
                        if t - self._exec_time(prev.t_s) <= self.options.watchdog_s:
                            self._inject(t)
                        else:  # ... unless it is already older than the watchdog (a backlog): superseded, counted
                            self.tips_superseded += 1
                    new_tip = True
                    self._latest["tip"] = s
                    self._last_tip_rx = self.executor.to_time(rec.rx_ns)
                elif s.valid:
                    self._latest[key] = s
        if new_tip:
            self._inject(t)
        if feed is not None:
            self._surface_step(t)

    def _surface_message(self, rec, images: dict) -> None:
        """An IMAGE of the pair, the CameraCalibration STRING or the LeftCameraToTracker TRANSFORM."""
        from trocar.io.igtl import Image, String, Transform

        feed, msg, dev = self.surface_feed, rec.message, self.options.devices
        name = msg.device_name
        if name in images and isinstance(msg.content, Image):
            if self.options.camera is not None:  # --camera: its frames only
                feed.counts["ignored_images"] = feed.counts.get("ignored_images", 0) + 1
                return
            t_rx = rec.rx_ns * 1e-9
            off = self._sources["tip"].clock.offset_s
            t_send = float(msg.timestamp_s)
            t_cap = min(t_rx, t_send + off) if (off is not None and t_send > 0) else t_rx
            key = msg.metadata.get("FrameNumber") or round(t_send, 6)
            feed.offer(images[name], key, self._exec_time(t_cap), msg.content.pixels)
        elif (
            name == dev.get("calibration", "CameraCalibration")
            and isinstance(msg.content, String)
            and self.options.camera_calibration is None
        ):
            try:
                feed.set_calibration(
                    StereoCalibration.from_json(json.loads(msg.content.text), self.options.T_world_tracker, name)
                )
            except (ValueError, ValidationError) as exc:
                feed.counts["bad_calibration"] = feed.counts.get("bad_calibration", 0) + 1
                self._say(f"{name} refused: {exc}")
        elif (
            name == dev.get("camera", "LeftCameraToTracker")
            and isinstance(msg.content, Transform)
            and self.options.camera_calibration is None
        ):
            feed.set_pose_mm(np.asarray(msg.content.matrix, dtype=float))

    def offer_connect_messages(self, records) -> None:
        """Messages read before the loop was built (e.g. with ``BenchSimInfo`` at connect): the camera's
        calibration and pose are kept (they are sent once); the rest is stale by now and dropped."""
        if self.surface_feed is None:
            return
        dev = self.options.devices
        keep = (dev.get("calibration", "CameraCalibration"), dev.get("camera", "LeftCameraToTracker"))
        for rec in records:
            if rec.message.device_name in keep:
                self._surface_message(rec, {})

    def _surface_step(self, t: float) -> None:
        """At most one surface update per call, after the tip's update (off the tip path)."""
        feed = self.surface_feed
        cam = self.options.camera
        if cam is not None:
            got = cam.take()
            if got is not None:
                t_grab, n, left, right = got
                feed.offer("left", n, self._exec_time(t_grab), left)
                feed.offer("right", n, self._exec_time(t_grab), right)
        if feed.pending():
            master = self._latest.get("master")
            feed.update(master.p_m if master is not None else None, t)

    def _inject(self, t: float) -> None:
        L = self._latest
        master = L.get("master")
        p_wrist, t_wrist = self._robot_wrist()
        if master is None or not math.isfinite(t_wrist):
            return  # not armed yet: no desired tip or no wrist
        tip = L.get("tip")
        ws = L.get("wrist_sensor")
        truth = L.get("truth")
        tip_ok = tip is not None and tip.valid
        sample = LiveSample(
            self._last_tip_rx if self._last_tip_rx is not None else t,
            tip.p_m if tip_ok else None,
            tip.T_world_tool[:3, 2].copy() if tip_ok else None,
            self._exec_time(tip.t_s) if tip is not None else -math.inf,
            tip.status if tip is not None else "NONE",
            p_wrist,
            t_wrist,
            ws.T_world_tool[:3, 2].copy() if ws is not None else None,
            master.p_m,
            truth.p_m if truth is not None else _NAN3,
            (t_wrist,),
            self.surface_feed.patch if self.surface_feed is not None else None,
        )
        # the executor's inject: this sample is handled now, on its own (diagram.inject would hold it to the
        # end of the callback, and two tips of one burst would reach the controller as one)
        self.executor.inject("sample", t, sample)

    # ------------------------------------------------------------------ output
    def _command(self, t: float, so) -> None:
        from trocar.control.safety import SafetyState

        if so.event:
            self.safety_events[so.event] = self.safety_events.get(so.event, 0) + 1
        if so.state is SafetyState.FAULT:
            if so.event == "fault":
                self._fault(f"safety monitor: {so.message}")
            return
        if self.robot._state is not OperatingState.ENABLED:
            return
        T = np.eye(4)
        T[:3, 3] = so.p_wrist_setpoint_world
        try:
            self.robot.servo_cp(T)
            self.servo_sent += 1
        except (RobotError, ValidationError) as exc:
            self.servo_failed += 1
            self._fault(f"robot: {exc}")
            return
        sample = self.diagram.output("sample")
        if math.isfinite(sample.t_rx_s):
            self.latency_ms.append(1e3 * (self.executor.now() - sample.t_rx_s))

    def _record(self, t: float, r: _RecordInputs) -> None:
        s, reg, c, so = r.sample, r.region, r.control, r.safety
        if c.fallback:
            self.fallbacks[c.fallback] = self.fallbacks.get(c.fallback, 0) + 1
        p_tip = s.p_tip_world if s.p_tip_world is not None else _NAN3
        self.rows.append(
            (
                t,
                s.t_rx_s,
                s.t_tip_s,
                s.t_wrist_s,
                s.p_tip_true_world,
                p_tip,
                reg.p_tip_adjusted_world,
                s.p_master_world,
                s.p_wrist_world,
                c.p_wrist_desired_world,
                so.p_wrist_setpoint_world,
                c.fallback,
                so.state.value,
                so.event,
                bool(c.hold),
                s.tip_status,
                self.latency_ms[-1] if self.latency_ms else math.nan,
                bool(reg.conservative),
            )
        )
        if self.surface_feed is not None:
            self.conservative_updates += int(reg.conservative)
            if self._was_conservative and not reg.conservative:
                self.conservative_exits += 1
            self._was_conservative = bool(reg.conservative)
        if self.publisher is not None:
            try:
                self.publisher.publish(
                    p_tip_world=p_tip if s.p_tip_world is not None else None,
                    tip_direction=s.tip_direction_world,
                    p_tip_desired_world=reg.p_tip_adjusted_world,
                    p_wrist_world=s.p_wrist_world,
                    wall=self._wall_plane(),
                    state=so.state.value,
                    fallback=c.fallback or None,
                )
            except Exception as exc:  # noqa: BLE001 - the scene is for people watching; a failure never stops the loop
                self.publish_errors += 1
                if self.publish_errors == 1:  # said once, counted in the summary
                    self._say(f"publish failed (the loop goes on): {type(exc).__name__}: {exc}")

    def _wall_plane(self):
        if self.surface_feed is None:
            return self.fixture.plane
        return self.diagram.system("fixture").tracked.fixture.plane

    # ------------------------------------------------------------------ supervision
    def _fault(self, reason: str) -> None:
        """The first cause is kept (a dying bench is seen by the tracker and the robot at once)."""
        if self._awaiting_ack or self.reason is not None:
            return
        self.fault_t_monotonic_s = time.monotonic()
        self.robot.fault(reason)
        if self.options.interactive:
            self._awaiting_ack = True
            self.last_fault_reason = reason
            self._say(f"FAULT: {reason}; press Enter to acknowledge and re-enable")
            return
        self.reason = f"fault: {reason}"
        self.exit_code = EXIT_FAULT
        self.executor.stop("fault")

    def _acknowledge(self, t: float) -> None:
        try:
            line = sys.stdin.readline()
        except (OSError, ValueError):
            line = ""
        if not self._awaiting_ack or line == "":
            return
        p, _ = self._robot_wrist()
        try:
            self.robot.enable()
        except RobotError as exc:
            self._say(f"cannot re-enable: {exc}")
            return
        if np.isfinite(p).all():
            self.diagram.system("safety").acknowledge(p)
        self.diagram.system("controller").reset()
        self._awaiting_ack = False
        self.fault_acknowledged += 1
        self._say("fault acknowledged: re-enabled")

    def _watch(self, t: float, diagram) -> bool:
        """After each heartbeat tick: the robot's own watchdog, the lost-tracker checks, the status line."""
        if self.robot.update() is OperatingState.FAULT and not self._awaiting_ack and self.reason is None:
            self._fault(f"robot: {self.robot.fault_reason}")
        if not self.tracker.connected:
            self._fault("lost tracker: connection closed")
        elif self._last_tracker_rx is not None and t - self._last_tracker_rx > self.options.tracker_timeout_s:
            self._fault(f"lost tracker: no message for {1e3 * (t - self._last_tracker_rx):.0f} ms")
        if self.options.status and t >= self._next_status:
            self._next_status = t + self.options.status_period_s
            self._status(t)
        return False

    def _say(self, text: str) -> None:
        try:
            self.stream.write(text + "\n")
            self.stream.flush()
        except (OSError, ValueError):
            pass

    def _status(self, t: float) -> None:
        n = len(self.rows)
        rate = n / t if t > 0 else 0.0
        late = self.executor.tick_log["lateness_s"][-500:].tolist()
        p99 = 1e3 * float(np.percentile(late, 99)) if late else float("nan")
        state = self.rows[-1][12] if self.rows else "-"
        fb = ",".join(f"{k}:{v}" for k, v in self.fallbacks.items()) or "none"
        lat = f"{np.median(self.latency_ms[-500:]):.2f}" if self.latency_ms else "-"
        surf = ""
        if self.surface_feed is not None:
            c = self.surface_feed.counts
            surf = f"  surface {c['updates']} ({c['lost']} lost){' CONSERVATIVE' if self._was_conservative else ''}"
        self._say(
            f"live t={t:6.1f} s  {rate:5.1f} Hz  lateness p99 {p99:.2f} ms  rx->servo {lat} ms  {state}  "
            f"robot {self.robot._state.value}  fallbacks {fb}{surf}"
        )

    # ------------------------------------------------------------------ run
    def warm_up(self) -> dict:
        """Step the controller on synthetic samples, then reset it: its compiled kernels (the flexion fit, the
        Jacobian, the straight fallback) compile or load now, not in the first ticks (1.5-4.5 s on a loaded
        machine with a cold cache). The samples: a rod through the port bent by a small port force (the
        small-deflection beam of eq. (5)-(6): end slopes ``beam_slope``), which the flexed model fits, and
        a straight one, which it cannot (``fit_failed``: the straight fallback). Returns the fallbacks seen."""
        from trocar.control import TipControllerInputs
        from trocar.instruments._flexible import beam_slope
        from trocar.io.igtl import Message, Transform, decode, encode

        decode(
            encode(Message("WarmUp", Transform(np.eye(4)), header_version=2, metadata={"TransformStatus": "OK"}))
        )  # the codec's kernels
        if self.surface_feed is not None:
            self._warm_up_surface()
        g = self.geo
        p_w = (
            g.p_wrist_initial_world
            if g.p_wrist_initial_world is not None
            else g.p_port_world + 0.5 * g.rod_length_m * g.normal_out_world
        )
        a = float(np.linalg.norm(g.p_port_world - p_w))
        if not 0.0 < a < g.rod_length_m:
            return {}
        ex = (g.p_port_world - p_w) / a
        ey = np.cross([0.0, 0.0, 1.0], ex)
        if np.linalg.norm(ey) < 0.1:
            ey = np.cross([1.0, 0.0, 0.0], ex)
        ey /= np.linalg.norm(ey)
        ctrl = self.diagram.system("controller")
        seen: dict[str, int] = {}
        for k, force_n in enumerate((0.2, 0.0, 0.5)):
            s0, sL = beam_slope([0.0, g.rod_length_m], a, force_n, g.rod_length_m, g.EI_n_m2)
            t_w = (ex + s0 * ey) / math.hypot(1.0, s0)
            t_t = (ex + sL * ey) / math.hypot(1.0, sL)
            p_t = p_w + g.rod_length_m * ex
            out = ctrl.step(
                1e-3 * k,
                TipControllerInputs(
                    p_t + 1e-3 * ex, p_w, t_w, g.p_port_world, p_t + 1e-6 * k * ey, t_t, 1e-3 * k, 1e-3 * k
                ),
            )
            seen[out.fallback or "none"] = seen.get(out.fallback or "none", 0) + 1
            ctrl.reset()
        return seen

    @staticmethod
    def _warm_up_surface() -> None:
        """The surface tracker's kernels on a synthetic textured pair (a throwaway tracker): its first update
        takes 0.25-0.45 s cold, against 1.5 ms warm, and must not happen inside the loop."""
        from trocar.io.igtl import Image, Message, decode, encode
        from trocar.perception import SurfaceTracker

        tex = (
            np.random.default_rng(0).integers(0, 256, (120, 200)).astype(np.uint8)
        )  # a fixed pattern, not a trial's draw
        # a fronto-parallel plane at 24 px disparity (right = left shifted); C-contiguous and writable as SurfaceFeed
        # hands them over (numba compiles one kernel per array layout: a view here would warm up the wrong one)
        left, right = np.ascontiguousarray(tex[:, 24:184]), np.ascontiguousarray(tex[:, :160])
        decode(encode(Message("WarmUp", Image.from_array(left), header_version=2)))
        tr = SurfaceTracker((30, 8, 104, 104), knots=(6, 6), disparity_range=(-32.0, -16.0), levels=2)
        for _ in range(2):
            tr.update(left, right)

    def start(self) -> None:
        """Enable (and home if needed) the robot; wait for the tracker's connection."""
        self.warm_up()
        deadline = time.monotonic() + self.options.connect_timeout_s
        for c in self._clients():
            while not c.connected and time.monotonic() < deadline:
                c.pump(0.01)
            if not c.connected:
                raise RobotError(f"tracker at {c.address} not reachable within {self.options.connect_timeout_s:g} s")
        self.robot.enable()
        if not self.robot.is_homed:
            self.robot.home()
        m = self.robot.measured_cp()
        if not m.valid:
            raise RobotError(f"{self.robot.name} reports no valid measured_cp after enable")
        # the monitor starts from where the robot is (not from the bench's nominal start): its setpoint is
        # the measured wrist, as after an acknowledged fault
        self.diagram.system("safety").acknowledge(np.array(m.p_world))

    def run(self) -> int:
        """Run for the duration (or until a fault or a signal); the robot is disabled at the end."""
        if self.options.interactive:
            try:
                self.executor.add_reader(sys.stdin, self._acknowledge)
            except (OSError, ValueError, AttributeError):
                pass
        try:
            self.executor.run(self.options.duration_s, until=self._watch)
        finally:
            self.robot.disable()
        sr = self.executor.stop_reason
        if self.reason is None:
            self.reason = {
                "duration": "duration",
                "SIGINT": "interrupted (SIGINT)",
                "SIGTERM": "terminated (SIGTERM)",
            }.get(sr, str(sr))
            self.exit_code = {"SIGINT": EXIT_SIGINT, "SIGTERM": EXIT_SIGTERM}.get(sr, EXIT_OK)
        return self.exit_code

    # ------------------------------------------------------------------ results
    def table(self):
        """The per-tick table (one row per outer-loop update), with the flexion study's column names."""
        from trocar.runner import Trace

        names = (
            "t_s",
            "t_rx_s",
            "t_tip_sample_s",
            "t_wrist_sample_s",
            "p_tip_true_world",
            "p_tip_measured_world",
            "p_tip_desired_world",
            "p_master_world",
            "p_wrist_measured_world",
            "p_wrist_desired_world",
            "p_wrist_setpoint_world",
            "fallback",
            "safety_state",
            "safety_event",
            "hold",
            "tip_status",
            "latency_ms",
            "conservative",
        )
        cols: dict[str, Any] = {}
        for k, name in enumerate(names):
            vals = [r[k] for r in self.rows]
            if name.startswith("p_"):
                cols[name] = np.array(vals, dtype=float).reshape(-1, 3)
            else:
                cols[name] = np.array(
                    vals,
                    dtype=str
                    if name in ("fallback", "safety_state", "safety_event", "tip_status")
                    else (bool if name in ("hold", "conservative") else float),
                )
        p_true = cols["p_tip_true_world"]
        cols["depth_beyond_wall_m"] = (
            np.array([self.geo.depth_beyond_wall_m(p) for p in p_true]) if len(p_true) else np.zeros(0)
        )
        cols["tip_valid"] = (
            np.isfinite(cols["p_tip_measured_world"]).all(axis=1) if len(p_true) else np.zeros(0, dtype=bool)
        )
        return Trace.from_arrays(dict(self.geo.scene(), controller=self.options.controller), cols)

    def summary(self) -> dict:
        """Headline numbers: updates, rate, fallbacks, safety events, latency, incursion (with truth)."""
        trace = self.table()
        c = trace.columns
        n = len(trace)
        d = c["depth_beyond_wall_m"]
        finite = np.isfinite(d)
        lat = np.array(self.latency_ms)
        duration = float(self.executor.t)
        out = {
            "ended": self.reason,
            "exit_code": self.exit_code,
            "controller": self.options.controller,
            "duration_s": duration,
            "updates": n,
            "update_rate_hz": n / duration if duration > 0 else 0.0,
            "servo_sent": self.servo_sent,
            "servo_failed": self.servo_failed,
            "tips_superseded": self.tips_superseded,
            "fallbacks": dict(self.fallbacks),
            "safety_events": dict(self.safety_events),
            "safety_state_final": str(c["safety_state"][-1]) if n else None,
            "robot_state_final": self.robot._state.value,
            "robot_fault_reason": self.robot.fault_reason,
            "fault_monotonic_s": self.fault_t_monotonic_s,
            "last_fault_reason": self.last_fault_reason
            if self.reason is None or not self.reason.startswith("fault")
            else self.reason[7:],
            "fault_acknowledged": self.fault_acknowledged,
            "latency_rx_to_servo_ms": {
                "median": float(np.median(lat)) if lat.size else None,
                "p99": float(np.percentile(lat, 99)) if lat.size else None,
                "max": float(lat.max()) if lat.size else None,
                "n": int(lat.size),
            },
            "truth_available": bool(finite.any()),
            "igtl_tracker": {k: int(v) for k, v in self.tracker.stats.items()},
            "publish": None
            if self.publisher is None
            else {
                "sent": int(self.publisher.sent),
                "errors": self.publish_errors,
                "dropped": int(self.publisher.dropped),
            },
        }
        if self.surface_feed is not None:
            out["surface"] = dict(
                self.surface_feed.stats(),
                conservative_updates=self.conservative_updates,
                conservative_exits=self.conservative_exits,
                conservative_final=bool(c["conservative"][-1]) if n else None,
            )
        if finite.any():
            dd = d[finite]
            out["incursion"] = {
                "max_depth_mm": 1e3 * max(float(dd.max()), 0.0),
                "time_in_region_pct": 100.0 * float(np.mean(dd > 0)),
                "samples": int(dd.size),
                # the true tip against the bench's fixed (nominal) wall: with a moving surface (bench-sim
                # --surface breathing) the tracked wall moves with the tissue, and this is not the incursion
                # beneath the moving tissue (live does not know the true surface)
                "wall": "nominal",
            }
        return out
