"""Why an OpenIGTLink message was refused: one exception class per rejection kind.

Every class subclasses :class:`IgtlError` (a :class:`~trocar.errors.TrocarError` and a ``ValueError``),
and has a short ``kind`` used as the key of the rejection counters (``stats["crc"]``, ...).
:class:`FramingError` is the one kind after which the byte stream cannot be trusted: the connection
is closed. After every other kind the message is skipped and the connection stays up.
"""

from __future__ import annotations

from trocar.errors import TrocarError


class IgtlError(TrocarError, ValueError):
    """An OpenIGTLink message (or stream) was refused; the message says what and why."""

    kind = "invalid"


class FramingError(IgtlError):
    """The stream's framing is broken (a body size beyond the bound): the connection is closed."""

    kind = "framing"


class HeaderError(IgtlError):
    """The 58-byte header is truncated or has an invalid field (version, type or device name)."""

    kind = "header"


class CrcError(IgtlError):
    """The body's CRC-64 does not match the header's."""

    kind = "crc"


class UnknownTypeError(IgtlError):
    """The message type is not one trocar decodes."""

    kind = "unknown_type"


class MalformedBodyError(IgtlError):
    """The body does not match its type's layout (sizes, counts, indices, encoding, extended header)."""

    kind = "malformed"


class NonRigidTransformError(IgtlError):
    """A TRANSFORM is not finite or its rotation is not orthonormal with det +1 within the tolerance."""

    kind = "non_rigid"


class UnitsError(IgtlError):
    """Metadata announces units other than millimetres (or a status other than OK, for a tracker sample)."""

    kind = "units"
