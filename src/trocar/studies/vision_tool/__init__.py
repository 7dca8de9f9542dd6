"""Tool tracking fused with kinematics (Hager et al., sec. IV-C and V-A/V-B, Fig. 9-13, 17).

The study ``vision-tool``: trials in :mod:`trocar.studies.vision_tool.trial`, the summary in
:mod:`trocar.studies.vision_tool.summary`, the report (from stored records only) in
:mod:`trocar.studies.vision_tool.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.vision_tool import report, trial
from trocar.studies.vision_tool.summary import summarize
from trocar.studies.vision_tool.trial import (
    OPTIONS,
    PAPER,
    REASONS,
    SEQUENCES,
    SOURCES,
    grid,
    make_sequence,
    track_sequence,
    write_overlay_sequence,
)

__all__ = [
    "STUDY",
    "OPTIONS",
    "PAPER",
    "REASONS",
    "SEQUENCES",
    "SOURCES",
    "grid",
    "make_sequence",
    "summarize",
    "track_sequence",
    "write_overlay_sequence",
]

STUDY = Study(
    name="vision-tool",
    description="Tool tracking (colour / multi-template SSD) fused with biased kinematics by a Kalman filter; 5 mm "
    "offset recovery",
    grid=grid,
    requires=("cv2",),
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=600.0,
)
