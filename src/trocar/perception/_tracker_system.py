"""The stereo trackers as time-stepped systems with one signature (the contract of :mod:`trocar.system`).

The surface tracker (Hager et al. IV-B, :class:`~trocar.perception.SurfaceTracker`) and both stereo
tool trackers (IV-C: the colour tracker :class:`~trocar.perception.tool_color.StereoColourTracker`
and the template tracker :class:`~trocar.perception.tool_template.StereoTemplateTracker`) are blocks
with the same input record, :class:`TrackerInputs`: the rectified stereo pair of one frame with its
capture time (:class:`StereoPair`) and, for a tool tracker, the predicted tool pose in both images
(:class:`ToolPrediction`, e.g. from the fusion estimator, projected). They are event-driven: a
camera block produces a frame, the tracker steps once.

Contract, all three:

- a frame whose capture time is not newer than the last one tracked (a repeated frame of a
  sample-and-hold bus, an out-of-order or NaN-stamped frame) is not tracked again: the previous
  output is returned unchanged;
- a non-finite pixel of a float image, or a non-finite prediction, is refused with a
  ``ValidationError`` naming the field;
- ``reset()`` returns to the state at construction (the tool trackers' colour models and
  references included).

The pure trackers keep their own methods; these wrappers only give them ports.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import EVENT, NAN3, LeafSystem, Record, all_finite, check_finite, check_rate, freeze_array
from trocar.errors import ValidationError
from trocar.perception._surface_tracker import SurfaceTracker


@dataclass(frozen=True)
class StereoPair(Record):
    """One rectified stereo frame: capture time (s) and the left and right images (grey (H, W) or RGB (H, W, 3))."""

    t_capture_s: float
    left_image: np.ndarray
    right_image: np.ndarray


@dataclass(frozen=True)
class ToolPrediction(Record):
    """Predicted tool pose in both rectified images (px, rad) and, for the template tracker, its depth (m,
    left camera frame) and out-of-plane rotations (rad), search range (px) and foreshortenings (``None``:
    the tracker's defaults)."""

    tip_left_uv_px: np.ndarray
    angle_left_rad: float
    tip_right_uv_px: np.ndarray
    angle_right_rad: float
    depth_m: float = math.nan
    elevation_rad: float = math.nan
    roll_rad: float = math.nan
    search_px: int | None = None
    foreshortening_left: float | None = None
    foreshortening_right: float | None = None


@dataclass(frozen=True)
class TrackerInputs(Record):
    """What every stereo tracker reads: the frame and (tool trackers) the prediction."""

    frame: StereoPair
    prediction: ToolPrediction | None = None


@dataclass(frozen=True)
class SurfaceTrackerOutputs(Record):
    """The tracked disparity surface of the ROI (px, paper's sign convention), for the frame captured at
    ``t_capture_s`` (``-inf`` and NaN before the first frame), with the tracker's verdicts."""

    t_capture_s: float
    disparity_px: np.ndarray
    confidence: float
    residual: float
    lost: bool
    initialised: bool


@dataclass(frozen=True)
class ToolTrackerOutputs(Record):
    """The tracked tool of the frame captured at ``t_capture_s`` (``-inf`` before the first).

    ``ok``: both images matched and the stereo check passed (``reason`` says why not: then the 3-D fields
    are NaN). ``p_tip_camera`` (m), ``axis_camera`` (unit) and ``R_camera_m2`` (m^2, the triangulation
    covariance) are in the left camera frame; ``tip_*_uv_px`` and ``angle_*_rad`` are the per-image
    estimates (the next frame's prediction when nothing better is known); ``dv_px`` the row disagreement.
    """

    t_capture_s: float
    ok: bool
    reason: str
    p_tip_camera: np.ndarray
    axis_camera: np.ndarray
    R_camera_m2: np.ndarray
    tip_left_uv_px: np.ndarray
    angle_left_rad: float
    tip_right_uv_px: np.ndarray
    angle_right_rad: float
    dv_px: float


def _check_frame(frame: StereoPair) -> None:
    if not isinstance(frame, StereoPair):
        raise ValidationError(f"Expected frame to be a StereoPair, got {type(frame).__name__}")
    for name in ("left_image", "right_image"):
        img = getattr(frame, name)
        if not isinstance(img, np.ndarray):
            raise ValidationError(f"Expected StereoPair.{name} to be an image array, got {type(img).__name__}")
        if img.dtype.kind == "f" and not bool(np.isfinite(img).all()):
            raise ValidationError(
                f"Expected StereoPair.{name} to be finite, got {int(np.sum(~np.isfinite(img)))} non-finite pixels"
            )


def _is_new(t_capture_s, t_last: float) -> bool:
    try:
        t = float(t_capture_s)
    except (TypeError, ValueError):
        raise ValidationError(
            f"Expected StereoPair.t_capture_s to be a number of seconds, got {t_capture_s!r}"
        ) from None
    return t > t_last  # NaN: never new


class SurfaceTrackerSystem(LeafSystem):
    """:class:`~trocar.perception.SurfaceTracker` as an event-driven block (see the module docstring).

    Parameters
    ----------
    tracker : SurfaceTracker
    rate_hz : float or None
        Declared rate (default event-driven: stepped once per new frame).
    """

    Inputs = TrackerInputs
    Outputs = SurfaceTrackerOutputs
    on_nan = "hold"  # a NaN capture time is never new: the last output is held
    on_stale = "hold"

    def __init__(self, tracker: SurfaceTracker, rate_hz: float | None = EVENT):
        if not isinstance(tracker, SurfaceTracker):
            raise ValidationError(f"Expected tracker a SurfaceTracker, got {type(tracker).__name__}")
        self.tracker = tracker
        self._tracker0 = copy.deepcopy(tracker)
        self.rate_hz = check_rate(rate_hz)
        x0, y0, w, h = tracker.roi
        self._initial = SurfaceTrackerOutputs(-math.inf, np.full((h, w), np.nan), math.nan, math.nan, True, False)
        self.reset()

    def reset(self) -> None:
        self.tracker = copy.deepcopy(self._tracker0)
        self._last = self._initial
        self._t_last = -math.inf

    def initial_output(self) -> SurfaceTrackerOutputs:
        return self._initial

    def step(self, t: float, inputs: TrackerInputs) -> SurfaceTrackerOutputs:
        frame = inputs.frame
        _check_frame(frame)
        if not _is_new(frame.t_capture_s, self._t_last):
            return self._last
        tr = self.tracker
        d = freeze_array(tr.update(frame.left_image, frame.right_image), copy=False)
        self._t_last = float(frame.t_capture_s)
        self._last = SurfaceTrackerOutputs(
            self._t_last, d, float(tr.confidence_), float(tr.residual_), bool(tr.lost_), bool(tr.initialised_)
        )
        return self._last


#: The float fields of a ToolPrediction.
_PREDICTION_FLOATS = (
    "tip_left_uv_px",
    "angle_left_rad",
    "tip_right_uv_px",
    "angle_right_rad",
    "depth_m",
    "elevation_rad",
    "roll_rad",
)


class ToolTrackerSystem(LeafSystem):
    """A stereo tool tracker (colour or template) as an event-driven block (see the module docstring).

    Parameters
    ----------
    tracker : StereoColourTracker or StereoTemplateTracker
        Ready to track (a colour tracker after its ``init``); anything with
        ``track_predicted(left, right, prediction) -> StereoToolEstimate``.
    rate_hz : float or None
        Declared rate (default event-driven).

    Notes
    -----
    A step needs a prediction (``inputs.prediction``; ``None`` is refused: a tool tracker only
    searches near a predicted pose). A NaN in a prediction field the tracker reads (its
    ``prediction_fields``, default all) is refused with a ``ValidationError`` naming the field; a
    field it does not read (the colour tracker's pose prior) is ignored; a NaN capture time is
    never new (the last output is held), and so is a frame not newer than the last one.
    """

    Inputs = TrackerInputs
    Outputs = ToolTrackerOutputs
    on_nan = {"*": "raise", "frame.t_capture_s": "hold"}
    on_stale = "hold"

    def __init__(self, tracker, rate_hz: float | None = EVENT):
        if not callable(getattr(tracker, "track_predicted", None)):
            raise ValidationError(
                "Expected tracker a stereo tool tracker (StereoColourTracker, StereoTemplateTracker), got "
                f"{type(tracker).__name__}"
            )
        self.tracker = tracker
        self._tracker0 = copy.deepcopy(tracker)
        self.rate_hz = check_rate(rate_hz)
        reads = tuple(getattr(tracker, "prediction_fields", _PREDICTION_FLOATS))
        self._checked = tuple(f for f in _PREDICTION_FLOATS if f in reads and not f.endswith("_uv_px"))
        self.on_nan = {
            **type(self).on_nan,
            **{f"prediction.{f}": "ignore" for f in _PREDICTION_FLOATS if f not in reads},
        }
        nan2 = np.full(2, np.nan)
        self._initial = ToolTrackerOutputs(
            -math.inf, False, "no_frame", NAN3, NAN3, np.full((3, 3), np.nan), nan2, math.nan, nan2, math.nan, math.nan
        )
        self.reset()

    def reset(self) -> None:
        self.tracker = copy.deepcopy(self._tracker0)
        self._last = self._initial
        self._t_last = -math.inf

    def initial_output(self) -> ToolTrackerOutputs:
        return self._initial

    def step(self, t: float, inputs: TrackerInputs) -> ToolTrackerOutputs:
        frame, pred = inputs.frame, inputs.prediction
        _check_frame(frame)
        if not isinstance(pred, ToolPrediction):
            raise ValidationError(
                "Expected TrackerInputs.prediction to be a ToolPrediction for a tool tracker, got "
                f"{type(pred).__name__}"
            )
        for name in ("tip_left_uv_px", "tip_right_uv_px"):
            v = getattr(pred, name)
            if not (isinstance(v, np.ndarray) and v.shape == (2,) and all_finite(v.astype(float))):
                raise ValidationError(f"Expected ToolPrediction.{name} to be a finite (2,) pixel position, got {v!r}")
        if not _is_new(frame.t_capture_s, self._t_last):
            return self._last
        check_finite(pred, *self._checked)
        est = self.tracker.track_predicted(frame.left_image, frame.right_image, pred)
        el, er = est.left, est.right
        self._t_last = float(frame.t_capture_s)
        self._last = ToolTrackerOutputs(
            self._t_last,
            bool(est.ok),
            str(est.reason),
            est.p_tip_m,
            est.axis,
            est.R_m2,
            np.asarray(el.tip_uv, dtype=float),
            float(el.angle_rad),
            np.asarray(er.tip_uv, dtype=float),
            float(er.angle_rad),
            float(est.dv_px),
        )
        return self._last
