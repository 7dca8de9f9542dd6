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
    OPTIONS,
    PAPER,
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
    "OPTIONS",
    "PAPER",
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
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=600.0,
)
