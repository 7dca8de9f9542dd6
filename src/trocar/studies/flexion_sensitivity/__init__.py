"""Where does Beasley & Howe's ordering appear? The flexion study over the bench's unknowns (sections II-F, III).

The study ``flexion-sensitivity``: trials in :mod:`trocar.studies.flexion_sensitivity.trial`, the summary in
:mod:`trocar.studies.flexion_sensitivity.summary`, the report (from stored records only) in
:mod:`trocar.studies.flexion_sensitivity.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.flexion_sensitivity import report, trial
from trocar.studies.flexion_sensitivity.report import COLUMNS
from trocar.studies.flexion_sensitivity.summary import cell_summary, holm, summarize
from trocar.studies.flexion_sensitivity.trial import (
    ALPHA,
    BASELINE,
    CONTROLLERS,
    LABEL,
    MAPS,
    OPTIONS,
    ORDER,
    PAIRS,
    PAPER,
    PERIOD_MS,
    QUICK_MAPS,
    QUICK_SWEEPS,
    SHORT,
    SWEEPS,
    TRACE_FRICTION,
    TRACE_WINDOW_S,
    cell_id,
    cell_overrides,
    check_options,
    grid,
)

__all__ = [
    "STUDY",
    "ALPHA",
    "BASELINE",
    "COLUMNS",
    "CONTROLLERS",
    "LABEL",
    "MAPS",
    "OPTIONS",
    "ORDER",
    "PAIRS",
    "PAPER",
    "PERIOD_MS",
    "QUICK_MAPS",
    "QUICK_SWEEPS",
    "SHORT",
    "SWEEPS",
    "TRACE_FRICTION",
    "TRACE_WINDOW_S",
    "cell_id",
    "cell_overrides",
    "cell_summary",
    "check_options",
    "grid",
    "holm",
    "summarize",
]

STUDY = Study(
    name="flexion-sensitivity",
    description="Beasley & Howe's controller ordering over the bench's unknowns: one-at-a-time sweeps and 3x3 maps, "
    "paired trials, Holm-corrected orderings",
    grid=grid,
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
    paired_axes=("cell", "controller"),
    check_options=check_options,
)
