"""The integrated image-guided study: flexion-corrected control with a vision-defined, moving forbidden region.

The study ``image-guided``: trials in :mod:`trocar.studies.image_guided.trial`, the summary in
:mod:`trocar.studies.image_guided.summary`, the report (from stored records only) in
:mod:`trocar.studies.image_guided.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.image_guided import report, trial
from trocar.studies.image_guided.summary import summarize
from trocar.studies.image_guided.trial import (
    DROPOUTS,
    LABELS,
    OPTIONS,
    PAPER,
    SHORT,
    SURFACE_GRID,
    TRACE_COLUMNS,
    check_options,
    config_key,
    grid,
    image_guided_trace,
    run_trial_log,
)

__all__ = [
    "STUDY",
    "DROPOUTS",
    "LABELS",
    "OPTIONS",
    "PAPER",
    "SHORT",
    "SURFACE_GRID",
    "TRACE_COLUMNS",
    "check_options",
    "config_key",
    "grid",
    "image_guided_trace",
    "run_trial_log",
    "summarize",
]

STUDY = Study(
    name="image-guided",
    description="Image-guided, flexion-corrected control: tracked breathing surface as forbidden region, "
    "EM/vision/kinematic tip fusion",
    grid=grid,
    requires=("cv2",),
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    paired_axes=("surface", "fixture", "controller"),
    check_options=check_options,
    trial_timeout_s=300.0,
    trace_columns=TRACE_COLUMNS,
)
