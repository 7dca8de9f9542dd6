"""Named homing errors, shared by the state machine (``_machine``) and the log analysis (``_log_analysis``).

Every error is a :class:`HomingError` (``TrocarError``, ``RuntimeError``): the command line prints
its message as one line and exits 1. The message says what happened, in which sweep and
direction, and at which position.
"""

from __future__ import annotations

from trocar.errors import TrocarError


class HomingError(TrocarError, RuntimeError):
    """Homing failed; the message says what happened and where."""


class NoContactError(HomingError):
    """No wall contact within the travel limit of a sweep (or in any sweep of a log toward a wall)."""


class SingleWallError(NoContactError):
    """A log reaches one wall only: it has no sweep toward the other wall."""


class ContactBeforeMovementError(HomingError):
    """The current rose (or the motor stalled) before the motor had moved."""


class SafetyLimitError(HomingError):
    """The measured current exceeded the safety limit (the report's 2.0 A continuous)."""


class CommunicationTimeoutError(HomingError):
    """Samples stopped arriving (or the bus failed) during homing."""


class InconsistentSweepsError(HomingError):
    """The home (or wall) estimates of the sweeps spread more than the tolerance."""


class TooFewSamplesError(HomingError):
    """A log, a sweep or a contact rise has too few samples to be analysed."""


class TimestampError(HomingError):
    """The timestamps of a log are not finite and strictly increasing."""


class PositionJumpError(HomingError):
    """Consecutive positions differ by more than the motion allows (a corrupted register)."""
