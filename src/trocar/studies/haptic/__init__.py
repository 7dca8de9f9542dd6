"""The 5-DOF haptic interface for large-organ laparoscopy (haptic interface paper): reproduction.

The study ``haptic``: trials in :mod:`trocar.studies.haptic.trial`, the summary in :mod:`trocar.studies.haptic.summary`,
the report (from stored records only) in :mod:`trocar.studies.haptic.report`; ``STUDY`` here."""

from trocar.runner import Study
from trocar.studies.haptic import report, trial
from trocar.studies.haptic.summary import summarize
from trocar.studies.haptic.trial import FULL_WALL_N_PER_MM, OPTIONS, PAPER, QUICK_WALL_N_PER_MM, TRACE_HZ, grid

__all__ = ["STUDY", "FULL_WALL_N_PER_MM", "OPTIONS", "PAPER", "QUICK_WALL_N_PER_MM", "TRACE_HZ", "grid", "summarize"]

STUDY = Study(
    name="haptic",
    description="5-DOF gimbal haptic interface: isotropy, link synthesis, torque sizing, 1 kg tracking, virtual wall "
    "(haptic interface paper)",
    grid=grid,
    trial=trial.trial,
    summarize=summarize,
    report=report.report,
    headline=report.headline,
    options=OPTIONS,
    paper=PAPER,
    trial_timeout_s=300.0,
)
