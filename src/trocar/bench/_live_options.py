"""What ``trocar live`` runs: :class:`LiveOptions` (the controller, the watchdogs, the wall, the executor) and the
default OpenIGTLink device names (:data:`DEFAULT_DEVICES`, those of ``trocar bench-sim``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trocar.bench._devices import DEVICES
from trocar.bench._live_geometry import StereoCalibration

__all__ = ["DEFAULT_DEVICES", "LiveOptions"]

#: The devices of ``trocar bench-sim`` (one table, :mod:`trocar.bench._devices`).
DEFAULT_DEVICES = DEVICES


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
