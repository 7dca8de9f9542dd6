"""Stereo surface tracking study (Hager et al., sec. IV-B and V-A): ours against OpenCV.

The study ``vision-surface``: trials in :mod:`trocar.studies.vision_surface.trial`, the summary in
:mod:`trocar.studies.vision_surface.summary`, the report (from stored records only) in
:mod:`trocar.studies.vision_surface.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.vision_surface import report, trial
from trocar.studies.vision_surface.summary import summarize
from trocar.studies.vision_surface.trial import (
    CONDITIONS,
    METHODS,
    MOTORCYCLE_RANGE,
    MOTORCYCLE_REGIONS,
    SCENES,
    SYNTHETIC_RANGE,
    SYNTHETIC_ROI,
    check_options,
    grid,
)

__all__ = [
    "STUDY",
    "CONDITIONS",
    "METHODS",
    "MOTORCYCLE_RANGE",
    "MOTORCYCLE_REGIONS",
    "SCENES",
    "SYNTHETIC_RANGE",
    "SYNTHETIC_ROI",
    "check_options",
    "grid",
    "summarize",
]

STUDY = Study(
    name="vision-surface",
    check_options=check_options,
    description="Stereo surface tracking (B-spline disparity, ZSSD Gauss-Newton) vs OpenCV SGBM/BM; respiration and "
    "heart rates",
    grid=grid,
    requires=("cv2", "skimage"),
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options={
        "knots": "8x6",
        "motorcycle_knots": "4x4",
        "iterations": 10,
        "frame_rate_hz": 30.0,
        "respiration_bpm": 75.0,
        "heart_bpm": 120.0,
        "savgol_window_s": 0.7,
        "savgol_polyorder": 2,
    },
    paper={
        "eye_testbed_depth_resolution_mm_per_px": 3.0,
        "eye_testbed_baseline_m": 0.18,
        "eye_testbed_focal_length_m": 0.012,
        "rat_respiration_bpm": 75.0,
        "video_rate_fps": 30.0,
        "table_i": "not recoverable from the extracted text",
    },
    trial_timeout_s=600.0,
)
