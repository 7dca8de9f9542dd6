"""``trocar live --wall tracked``: stereo frames in, the tracked surface patch near the desired tip out.

- :class:`SurfaceFeed`: LeftImage / RightImage IMAGE pairs (or a camera's frames) matched into pairs, the newest
  pair tracked by :class:`~trocar.perception.SurfaceTrackerSystem` (Hager et al. IV-B), the patch near the
  desired tip triangulated into the world by the :class:`~trocar.bench.StereoCalibration`;
- :class:`OpenCVStereoCamera`: a side-by-side stereo camera through OpenCV (``--camera opencv:INDEX``, the
  vision extra), read by a thread that keeps the newest frame;
- :func:`parse_camera`: ``opencv:INDEX`` -> INDEX.
"""

from __future__ import annotations

import importlib
import json
import math
import time

import numpy as np

from trocar._contract import freeze_array
from trocar.bench._live_config import StereoCalibration
from trocar.errors import ValidationError


def empty_patch():
    """A lost patch of no points, captured never (``-inf``): the surface before the first tracked pair."""
    from trocar.control import SurfacePatch

    return SurfacePatch(-math.inf, freeze_array(np.zeros((0, 3)), copy=False), 0.0, True)


class SurfaceFeed:
    """Stereo frames in, the tracked surface patch near the desired tip out (``--wall tracked``).

    Frames arrive as LeftImage / RightImage IMAGE pairs (matched by timestamp, or ``FrameNumber``) or from
    :class:`OpenCVStereoCamera`; the newest complete pair is tracked by
    :class:`~trocar.perception.SurfaceTrackerSystem` (Hager et al. IV-B) when :meth:`update` is called -- at most
    one update per call, older pairs are dropped and counted (the tracker keeps up with the newest frame rather
    than queueing). The patch is the tracker's disparity near ``p_master_world``, triangulated and mapped to the
    world by the calibration.
    """

    def __init__(self, calibration: StereoCalibration | None = None, T_world_tracker=None):
        # imported now (a side effect only): the tracker is made when the calibration arrives, inside the loop
        importlib.import_module("trocar.sim.image_guided.scene")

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
        self.last_pair = None  # the pair tracked last
        self.patch = empty_patch()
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
        # a copy: IMAGE pixels are a read-only view of the received body (and one kernel layout)
        a = np.array(a, order="C")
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

    def drop_pending(self) -> None:
        """Forget the pair not yet tracked and the unmatched halves (their capture times were stamped on a clock
        that is about to be restarted: the waiting stage's pair proves the frames flow, the run tracks new ones)."""
        self._pair = None
        for half in self._half.values():
            half.clear()

    def update(self, p_master_world, t: float = 0.0):
        """Track the newest pair (if any), then the patch near ``p_master_world``; returns the patch (held)."""
        from trocar.control import SurfacePatch
        from trocar.perception import StereoPair, TrackerInputs

        if self.pending():
            t_cap, left, right = self._pair
            self._pair = None
            self.last_pair = (t_cap, left, right)  # the pair tracked last (for the live view)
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
                freeze_array(pts, copy=False)
                self.patch = SurfacePatch(float(out.t_capture_s), pts, float(out.confidence), bool(out.lost))
        return self.patch

    def view_points(self, p_world, half_width_m: float = 0.02, count: int = 9):
        """The tracked surface around ``p_world`` for people watching (Slicer, Foxglove): a ``count x count``
        grid over ``+-half_width_m`` (the controller's patch is the 5 x 5 over +-5 mm near the tip), N x 3 m
        world with the NaN disparities dropped; None before the first update."""
        if self._last is None or p_world is None or not np.isfinite(p_world).all():
            return None
        return self.calibration.points_near(
            self._last.disparity_px, self.system.tracker.roi, p_world, half_width_m=half_width_m, count=count
        )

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
                f"Expected --camera opencv:{self.index} to be an OpenCV camera that opens, "
                f"got none at index {self.index}"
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


def surface_message(feed: SurfaceFeed, rec, images: dict, options, clock_offset_s, exec_time, say) -> None:
    """One received message for ``feed``: an IMAGE of the pair (``images``: device -> "left" / "right"; its
    capture time from the sender's timestamp and the tracker's ``clock_offset_s``, on the loop's clock through
    ``exec_time``), the ``CameraCalibration`` STRING or the ``LeftCameraToTracker`` TRANSFORM (both ignored when
    ``options.camera_calibration`` was given); a bad calibration is counted and said (``say``)."""
    from trocar.io.igtl import Image, String, Transform

    msg, dev = rec.message, options.devices
    name = msg.device_name
    if name in images and isinstance(msg.content, Image):
        if options.camera is not None:  # --camera: its frames only
            feed.counts["ignored_images"] = feed.counts.get("ignored_images", 0) + 1
            return
        t_rx = rec.rx_ns * 1e-9
        t_send = float(msg.timestamp_s)
        off = clock_offset_s
        t_cap = min(t_rx, t_send + off) if (off is not None and t_send > 0) else t_rx
        key = msg.metadata.get("FrameNumber") or round(t_send, 6)
        feed.offer(images[name], key, exec_time(t_cap), msg.content.pixels)
    elif (
        name == dev.get("calibration", "CameraCalibration")
        and isinstance(msg.content, String)
        and options.camera_calibration is None
    ):
        try:
            feed.set_calibration(
                StereoCalibration.from_json(json.loads(msg.content.text), options.T_world_tracker, name)
            )
        except (ValueError, ValidationError) as exc:
            feed.counts["bad_calibration"] = feed.counts.get("bad_calibration", 0) + 1
            say(f"{name} refused: {exc}")
    elif (
        name == dev.get("camera", "LeftCameraToTracker")
        and isinstance(msg.content, Transform)
        and options.camera_calibration is None
    ):
        feed.set_pose_mm(np.asarray(msg.content.matrix, dtype=float))
