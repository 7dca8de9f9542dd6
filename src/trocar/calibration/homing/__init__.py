"""Sensorless home-position calibration from motor current (pure): one concept, one package.

Yi, *Home position tuning for endoscopic surgical robots*, sections 3.2, 4.2.2-4.2.5: the distal pulley is
swept until its tip meets one channel wall (the motor current rises), then the other, and the home is the
midpoint of the two contact angles, ``theta_home = (theta_1 + theta_2) / 2`` (4.2.5).

This package is the one import path of homing; each name is defined in one private module:

- ``_machine``: :class:`HomingStateMachine` (samples in, commands out; the ``baseline`` and ``improved``
  methods), :func:`replay` of a log through it, and the contact detection it runs (:func:`moving_average`,
  :func:`threshold_current`, :func:`detect_threshold_contact`, :func:`fit_contact_onset`);
- ``_records``: :class:`HomingSample`, :class:`HomingCommand`, :class:`ServoCommandInputs`,
  :class:`HomingConfig`, :class:`Contact`, :class:`HomingResult` and :data:`METHODS`;
- ``_errors``: the named :class:`HomingError` subclasses;
- the home from *any* recorded sweep log, :func:`analyse_log`, by step: ``_log_reading`` (registers to units,
  :data:`UNITS`; the sweeps, :class:`SweepSegment`), ``_sweep_fit`` (one sweep's wall contact by the hinge model:
  :class:`HingeFit`, :func:`fit_hinge`, :class:`WallContact`) and ``_log_analysis`` (lag, walls, home and its
  uncertainty; :func:`analyse_log` and its result :class:`LogAnalysis`).
"""

from trocar.calibration.homing._errors import (
    CommunicationTimeoutError,
    ContactBeforeMovementError,
    HomingError,
    InconsistentSweepsError,
    NoContactError,
    PositionJumpError,
    SafetyLimitError,
    SingleWallError,
    TimestampError,
    TooFewSamplesError,
)
from trocar.calibration.homing._log_analysis import LogAnalysis, analyse_log
from trocar.calibration.homing._log_reading import UNITS, SweepSegment
from trocar.calibration.homing._machine import (
    HomingStateMachine,
    detect_threshold_contact,
    fit_contact_onset,
    moving_average,
    replay,
    threshold_current,
)
from trocar.calibration.homing._records import (
    METHODS,
    Contact,
    HomingCommand,
    HomingConfig,
    HomingResult,
    HomingSample,
    ServoCommandInputs,
)
from trocar.calibration.homing._sweep_fit import HingeFit, WallContact, fit_hinge

__all__ = [
    "HomingError",
    "NoContactError",
    "ContactBeforeMovementError",
    "SafetyLimitError",
    "CommunicationTimeoutError",
    "InconsistentSweepsError",
    "SingleWallError",
    "TooFewSamplesError",
    "TimestampError",
    "PositionJumpError",
    "HomingSample",
    "HomingCommand",
    "ServoCommandInputs",
    "HomingConfig",
    "Contact",
    "HomingResult",
    "HomingStateMachine",
    "moving_average",
    "threshold_current",
    "detect_threshold_contact",
    "fit_contact_onset",
    "replay",
    "analyse_log",
    "LogAnalysis",
    "WallContact",
    "SweepSegment",
    "HingeFit",
    "fit_hinge",
    "UNITS",
    "METHODS",
]
