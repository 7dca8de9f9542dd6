"""MX-106 (Protocol 2.0) control-table items and the pure register codec.

Source: ROBOTIS e-Manual, *MX-106(2.0)* control table (MX(2.0) firmware). Every item used by
trocar carries its address, size in bytes, signedness and unit, so the driver and the emulator
share one definition and raw register values never leak past this boundary without a unit.

Signed registers are two's complement (Yi's report section 4.2.1; note the report's worked
example is garbled by the extraction into 19 bits: Present Current is a *16-bit* signed
register, so e.g. ``0xFE47`` decodes to ``-441``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from trocar.errors import ValidationError

__all__ = [
    "RegisterItem",
    "MX106",
    "MX106_MODEL_NUMBER",
    "TICKS_PER_REV",
    "DEG_PER_TICK",
    "CURRENT_A_PER_UNIT",
    "VELOCITY_RPM_PER_UNIT",
    "BUS_WATCHDOG_S_PER_UNIT",
    "OPERATING_MODE_CURRENT_BASED_POSITION",
    "HARDWARE_ERROR_BITS",
    "to_signed",
    "to_unsigned",
    "encode_le",
    "decode_le",
    "ticks_from_deg",
    "deg_from_ticks",
    "rad_from_ticks",
    "ticks_from_rad",
    "amps_from_current_raw",
    "current_raw_from_amps",
    "rad_s_from_velocity_raw",
    "velocity_raw_from_rad_s",
    "describe_hardware_error",
]

MX106_MODEL_NUMBER = 321
"""Model Number (address 0) of an MX-106 running the Protocol 2.0 firmware."""

TICKS_PER_REV = 4096
DEG_PER_TICK = 360.0 / TICKS_PER_REV  # 0.087890625 deg, report eq. in 4.2.5
CURRENT_A_PER_UNIT = 3.36e-3  # Present/Goal Current, Current Limit: 3.36 mA per unit
VELOCITY_RPM_PER_UNIT = 0.229  # Present Velocity, Profile Velocity: 0.229 rev/min per unit
BUS_WATCHDOG_S_PER_UNIT = 0.020  # Bus Watchdog: 20 ms per unit, 1..127, 0 off, -1 tripped
OPERATING_MODE_CURRENT_BASED_POSITION = 5

HARDWARE_ERROR_BITS = {
    0: "input voltage error",
    2: "overheating error",
    3: "motor encoder error",
    4: "electrical shock error",
    5: "overload error",
}


@dataclass(frozen=True)
class RegisterItem:
    """One control-table item.

    Attributes
    ----------
    name : str
        e-Manual name, e.g. ``"Present Current"``.
    address : int
        Byte address in the control table.
    size : int
        Size in bytes (1, 2 or 4).
    signed : bool
        Two's complement when True.
    unit : str
        Physical unit of one raw count, e.g. ``"3.36 mA"``; ``"-"`` for enumerations.
    writable : bool
        False for read-only items.
    eeprom : bool
        True for EEPROM items (writable only with torque off).
    """

    name: str
    address: int
    size: int
    signed: bool
    unit: str
    writable: bool = True
    eeprom: bool = False

    @property
    def minimum(self) -> int:
        return -(1 << (8 * self.size - 1)) if self.signed else 0

    @property
    def maximum(self) -> int:
        return (1 << (8 * self.size - 1)) - 1 if self.signed else (1 << (8 * self.size)) - 1

    def decode(self, raw: int) -> int:
        """Value of the unsigned register word ``raw`` (two's complement if signed)."""
        return to_signed(raw, 8 * self.size) if self.signed else to_unsigned(raw, 8 * self.size)

    def encode(self, value: int) -> int:
        """Unsigned register word for ``value``; raises if out of the item's range."""
        value = int(value)
        if not self.minimum <= value <= self.maximum:
            raise ValidationError(
                f"Expected {self.name} (address {self.address}, {self.size} byte(s), "
                f"{'signed' if self.signed else 'unsigned'}) in [{self.minimum}, {self.maximum}], got {value}"
            )
        return value & ((1 << (8 * self.size)) - 1)


class MX106:
    """The MX-106(2.0) control-table items trocar uses (address, size, signedness, unit)."""

    MODEL_NUMBER = RegisterItem("Model Number", 0, 2, False, "-", writable=False, eeprom=True)
    FIRMWARE_VERSION = RegisterItem("Firmware Version", 6, 1, False, "-", writable=False, eeprom=True)
    ID = RegisterItem("ID", 7, 1, False, "-", eeprom=True)
    BAUD_RATE = RegisterItem("Baud Rate", 8, 1, False, "-", eeprom=True)
    RETURN_DELAY_TIME = RegisterItem("Return Delay Time", 9, 1, False, "2 us", eeprom=True)
    OPERATING_MODE = RegisterItem("Operating Mode", 11, 1, False, "-", eeprom=True)
    HOMING_OFFSET = RegisterItem("Homing Offset", 20, 4, True, "1 tick", eeprom=True)
    CURRENT_LIMIT = RegisterItem("Current Limit", 38, 2, False, "3.36 mA", eeprom=True)
    TORQUE_ENABLE = RegisterItem("Torque Enable", 64, 1, False, "-")
    HARDWARE_ERROR_STATUS = RegisterItem("Hardware Error Status", 70, 1, False, "-", writable=False)
    BUS_WATCHDOG = RegisterItem("Bus Watchdog", 98, 1, True, "20 ms")
    GOAL_CURRENT = RegisterItem("Goal Current", 102, 2, True, "3.36 mA")
    PROFILE_ACCELERATION = RegisterItem("Profile Acceleration", 108, 4, False, "214.577 rev/min^2")
    PROFILE_VELOCITY = RegisterItem("Profile Velocity", 112, 4, False, "0.229 rev/min")
    GOAL_POSITION = RegisterItem("Goal Position", 116, 4, True, "1 tick")
    REALTIME_TICK = RegisterItem("Realtime Tick", 120, 2, False, "1 ms", writable=False)
    MOVING = RegisterItem("Moving", 122, 1, False, "-", writable=False)
    PRESENT_CURRENT = RegisterItem("Present Current", 126, 2, True, "3.36 mA", writable=False)
    PRESENT_VELOCITY = RegisterItem("Present Velocity", 128, 4, True, "0.229 rev/min", writable=False)
    PRESENT_POSITION = RegisterItem("Present Position", 132, 4, True, "1 tick", writable=False)

    @classmethod
    def items(cls) -> list[RegisterItem]:
        """All items, by address."""
        found = [v for v in vars(cls).values() if isinstance(v, RegisterItem)]
        return sorted(found, key=lambda it: it.address)

    @classmethod
    def at(cls, address: int) -> RegisterItem | None:
        """The item starting at ``address`` (None when no item starts there)."""
        for it in cls.items():
            if it.address == address:
                return it
        return None


CONTROL_TABLE_SIZE = 147  # addresses 0..146 of the MX-106(2.0) table


def _check_bits(bits: int) -> None:
    if bits not in (8, 16, 32):
        raise ValidationError(f"Expected bits in (8, 16, 32), got {bits}")


def to_signed(raw: int, bits: int) -> int:
    """Two's-complement value of the unsigned ``bits``-bit word ``raw``.

    Yi section 4.2.1: if the most significant bit is set, the value is ``raw - 2**bits``
    (equivalently: invert all bits, add one, negate).
    """
    _check_bits(bits)
    raw = int(raw)
    if not 0 <= raw < (1 << bits):
        raise ValidationError(f"Expected raw in [0, {(1 << bits) - 1}] for a {bits}-bit register, got {raw}")
    return raw - (1 << bits) if raw & (1 << (bits - 1)) else raw


def to_unsigned(value: int, bits: int) -> int:
    """Unsigned ``bits``-bit word holding ``value`` (two's complement for negatives)."""
    _check_bits(bits)
    value = int(value)
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ValidationError(
            f"Expected value in [{-(1 << (bits - 1))}, {(1 << bits) - 1}] for {bits} bits, got {value}"
        )
    return value & ((1 << bits) - 1)


def encode_le(raw: int, size: int) -> bytes:
    """Little-endian bytes of the unsigned word ``raw`` (Dynamixel byte order)."""
    return int(raw).to_bytes(size, "little", signed=False)


def decode_le(data: bytes | bytearray | list[int]) -> int:
    """Unsigned value of little-endian ``data``."""
    return int.from_bytes(bytes(data), "little", signed=False)


def deg_from_ticks(ticks: float) -> float:
    """Angle in degrees of a position in encoder ticks (4096 per turn, Yi 4.2.5)."""
    return float(ticks) * DEG_PER_TICK


def ticks_from_deg(angle_deg: float) -> int:
    """Nearest encoder tick of an angle in degrees."""
    if not math.isfinite(angle_deg):
        raise ValidationError(f"Expected angle_deg to be finite, got {angle_deg}")
    return int(round(angle_deg / DEG_PER_TICK))


def rad_from_ticks(ticks: float) -> float:
    """Angle in radians of a position in encoder ticks."""
    return float(ticks) * (2.0 * math.pi / TICKS_PER_REV)


def ticks_from_rad(angle_rad: float) -> int:
    """Nearest encoder tick of an angle in radians."""
    if not math.isfinite(angle_rad):
        raise ValidationError(f"Expected angle_rad to be finite, got {angle_rad}")
    return int(round(angle_rad * TICKS_PER_REV / (2.0 * math.pi)))


def amps_from_current_raw(raw: int) -> float:
    """Current in A from the *unsigned* 16-bit Present Current word (sign decoded here)."""
    return to_signed(raw, 16) * CURRENT_A_PER_UNIT


def current_raw_from_amps(current_a: float) -> int:
    """Unsigned 16-bit Present/Goal Current word nearest to ``current_a``."""
    if not math.isfinite(current_a):
        raise ValidationError(f"Expected current_a to be finite, got {current_a}")
    units = int(round(current_a / CURRENT_A_PER_UNIT))
    units = max(-32768, min(32767, units))
    return to_unsigned(units, 16)


def rad_s_from_velocity_raw(raw: int) -> float:
    """Angular velocity in rad/s from the signed velocity value (0.229 rev/min units)."""
    return float(raw) * VELOCITY_RPM_PER_UNIT * 2.0 * math.pi / 60.0


def velocity_raw_from_rad_s(omega_rad_s: float) -> int:
    """Velocity units (0.229 rev/min) nearest to ``omega_rad_s``, at least 1 for nonzero speeds."""
    if not math.isfinite(omega_rad_s):
        raise ValidationError(f"Expected omega_rad_s to be finite, got {omega_rad_s}")
    units = int(round(abs(omega_rad_s) * 60.0 / (2.0 * math.pi) / VELOCITY_RPM_PER_UNIT))
    if omega_rad_s != 0.0 and units == 0:
        units = 1
    return int(math.copysign(units, omega_rad_s))


def describe_hardware_error(status: int) -> str:
    """Readable text of a Hardware Error Status byte (``"none"`` when 0)."""
    status = int(status)
    if status == 0:
        return "none"
    names = [text for bit, text in HARDWARE_ERROR_BITS.items() if status & (1 << bit)]
    unknown = status & ~sum(1 << b for b in HARDWARE_ERROR_BITS)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02X}")
    return ", ".join(names)
