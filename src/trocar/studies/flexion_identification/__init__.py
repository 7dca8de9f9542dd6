"""Identify the flexion bench's unstated parameters from Beasley & Howe's control arm (Straight-Calculate).

The study ``flexion-identification``: trials in :mod:`trocar.studies.flexion_identification.trial`, the fit in
:mod:`trocar.studies.flexion_identification.summary`, the report (from stored records only) in
:mod:`trocar.studies.flexion_identification.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.flexion_identification import report, trial
from trocar.studies.flexion_identification.summary import (
    ACCEPT_Z,
    cell_statistics,
    chi_square,
    fit_grid,
    profile,
    summarize,
    within,
)
from trocar.studies.flexion_identification.trial import (
    CONTROLLER,
    FIT_TARGETS,
    GRID,
    HELD_OUT,
    OPTIONS,
    PAPER,
    PARAMETERS,
    QUICK_GRID,
    check_options,
    grid,
)

__all__ = [
    "STUDY",
    "ACCEPT_Z",
    "CONTROLLER",
    "FIT_TARGETS",
    "GRID",
    "HELD_OUT",
    "OPTIONS",
    "PAPER",
    "PARAMETERS",
    "QUICK_GRID",
    "cell_statistics",
    "check_options",
    "chi_square",
    "fit_grid",
    "grid",
    "profile",
    "summarize",
    "within",
]

STUDY = Study(
    name="flexion-identification",
    description="Beasley & Howe: the flexion bench's rod inclination, silicone stiffness and tearing distance fitted "
    "to Straight-Calculate's depth and time in region",
    grid=grid,
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
    paired_axes=PARAMETERS,
    check_options=check_options,
)
