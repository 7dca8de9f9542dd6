"""Reproduction of Yi's home-position study (report section 5, Table 1, Fig. 5.1-5.12).

The study ``homing``: trials in :mod:`trocar.studies.homing.trial`, the summary in :mod:`trocar.studies.homing.summary`,
the report (from stored records only) in :mod:`trocar.studies.homing.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.homing import report, trial
from trocar.studies.homing.report import log_analysis_figure
from trocar.studies.homing.summary import summarize
from trocar.studies.homing.trial import METHOD_NAMES, OPTIONS, PAPER, SHEATHS, check_options, grid, log_plot_data

__all__ = [
    "STUDY",
    "METHOD_NAMES",
    "OPTIONS",
    "PAPER",
    "SHEATHS",
    "check_options",
    "grid",
    "log_analysis_figure",
    "log_plot_data",
    "summarize",
]

STUDY = Study(
    name="homing",
    description="Yi: sensorless home-position calibration, 3 sheaths x 3 contact angles x 6 trials, baseline vs "
    "improved",
    grid=grid,
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=120.0,
    check_options=check_options,
)
