"""What ``trocar live`` is told: its options, the tracker's registration, the bench's geometry, the stereo calibration.

One concept, the run's configuration (everything :class:`~trocar.bench.LiveLoop` is given besides its connections):

- :class:`LiveOptions`: the controller, the watchdogs, the wall, the executor, the OpenIGTLink device names
  (by default those of ``trocar bench-sim``, :data:`~trocar.bench.DEVICES`);
- :func:`load_registration`: ``T_world_tracker`` from ``--registration FILE``;
- :class:`LiveGeometry`: the port, the wall and the rod (Beasley & Howe's bench, Fig. 3), from bench-sim's
  ``BenchSimInfo`` or ``--geometry FILE``, mapped into the world;
- :class:`StereoCalibration`: the rectified stereo pair (``--wall tracked``; Hager et al. IV-B), from bench-sim's
  ``CameraCalibration`` or ``--camera-calibration FILE``, with the surface tracker it implies and the tracked
  points near the desired tip.

Network and file input is untrusted: every key is checked and a bad one is a
:class:`~trocar.errors.ValidationError` naming the source, the key and what was expected.
"""

from __future__ import annotations

import json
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
        from trocar.sim.image_guided.scene import tracking_roi

        cam = self.camera
        roi = tracking_roi(cam, self.working_distance_m)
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


@dataclass
class LiveOptions:
    """What ``trocar live`` runs (see the CLI's help for each)."""

    controller: str = "flex_track"
    duration_s: float = 60.0
    devices: dict = field(default_factory=lambda: dict(DEVICES))
    T_world_tracker: np.ndarray | None = None
    watchdog_s: float = 0.030
    tracking_error_limit_m: float = 0.010
    tracker_timeout_s: float = 0.1
    connect_timeout_s: float = 30.0  # each peer: its connection, BenchSimInfo, its first sample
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
