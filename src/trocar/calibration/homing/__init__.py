"""Sensorless home-position calibration from motor current (pure): one concept, one package.

Yi, *Home position tuning for endoscopic surgical robots*, sections 3.2, 4.2.2-4.2.5: the distal pulley is
swept until its tip meets one channel wall (the motor current rises), then the other, and the home is the
midpoint of the two contact angles, ``theta_home = (theta_1 + theta_2) / 2`` (4.2.5).

This package is the one import path of homing; each name is defined in one private module:

- ``_machine``: :class:`HomingStateMachine` (samples in, commands out; the ``baseline`` and ``improved``
  methods) and :func:`replay` of a log through it;
- ``_records``: :class:`HomingSample`, :class:`HomingCommand`, :class:`ServoCommandInputs`,
  :class:`HomingConfig`, :class:`Contact`, :class:`HomingResult` and :data:`METHODS`;
- ``_detect``: the contact detection (:func:`moving_average`, :func:`threshold_current`,
  :func:`detect_threshold_contact`, :func:`fit_contact_onset`);
- ``_errors``: the named :class:`HomingError` subclasses;
- ``_sweep_log``: :func:`analyse_log`, the home from *any* recorded sweep log, in steps: ``_sweep_decode``
  (registers to units, :data:`UNITS`), ``_sweep_segments`` (the sweeps), ``_sweep_hinge`` (the hinge model,
  :class:`HingeFit`, :func:`fit_hinge`), ``_sweep_contact`` (one sweep's wall contact), ``_sweep_walls`` (lag,
  walls, home and its uncertainty) and ``_sweep_results`` (:class:`LogAnalysis`, :class:`WallContact`,
  :class:`SweepSegment`).
"""

from trocar.calibration.homing._detect import (
    detect_threshold_contact,
    fit_contact_onset,
    moving_average,
    threshold_current,
)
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
from trocar.calibration.homing._machine import HomingStateMachine, replay
from trocar.calibration.homing._records import (
    METHODS,
    Contact,
    HomingCommand,
    HomingConfig,
    HomingResult,
    HomingSample,
    ServoCommandInputs,
)
from trocar.calibration.homing._sweep_decode import UNITS
from trocar.calibration.homing._sweep_hinge import HingeFit, fit_hinge
from trocar.calibration.homing._sweep_log import analyse_log
from trocar.calibration.homing._sweep_results import LogAnalysis, SweepSegment, WallContact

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
