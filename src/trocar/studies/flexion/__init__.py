"""The flexion study of Beasley & Howe (sections II-F, II-G, III): four controllers x synthetic subjects.

The study ``flexion``: trials in :mod:`trocar.studies.flexion.trial`, the summary in
:mod:`trocar.studies.flexion.summary`, the report (from stored records only) in :mod:`trocar.studies.flexion.report`;
``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.flexion import report, trial
from trocar.studies.flexion.summary import summarize
from trocar.studies.flexion.trial import (
    BENCHES,
    CONTROLLERS,
    FAULT_SCHEDULES,
    HIST_BIN_MM,
    HIST_BINS,
    LABELS,
    OPTIONS,
    ORDER_EXPECTED,
    PAPER,
    SENSOR_MODELS,
    TRACE_COLUMNS,
    TRACK_FITS,
    check_options,
    flexion_trace,
    grid,
    option_number,
    run_trial_log,
    sensor_error_model,
    subject_traits,
    synthetic_subject,
    trial_metrics,
    wrist_source,
)

__all__ = [
    "STUDY",
    "BENCHES",
    "CONTROLLERS",
    "FAULT_SCHEDULES",
    "HIST_BINS",
    "HIST_BIN_MM",
    "LABELS",
    "OPTIONS",
    "ORDER_EXPECTED",
    "PAPER",
    "SENSOR_MODELS",
    "TRACE_COLUMNS",
    "TRACK_FITS",
    "check_options",
    "flexion_trace",
    "grid",
    "option_number",
    "run_trial_log",
    "sensor_error_model",
    "subject_traits",
    "summarize",
    "synthetic_subject",
    "trial_metrics",
    "wrist_source",
]

STUDY = Study(
    name="flexion",
    description="Beasley & Howe: four Jacobian tip controllers x synthetic subjects, forbidden-region incursions "
    "(II-F, II-G, III)",
    grid=grid,
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
    check_options=check_options,
    trace_columns=TRACE_COLUMNS,
)
