"""Register map and codec of the MX-106(2.0): addresses, sizes, two's complement, units."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.devices import dynamixel as dx
from trocar.devices.dynamixel import MX106
from trocar.errors import ValidationError


@pytest.mark.parametrize(
    "item, address, size, signed",
    [
        (MX106.OPERATING_MODE, 11, 1, False),
        (MX106.HOMING_OFFSET, 20, 4, True),
        (MX106.CURRENT_LIMIT, 38, 2, False),
        (MX106.TORQUE_ENABLE, 64, 1, False),
        (MX106.HARDWARE_ERROR_STATUS, 70, 1, False),
        (MX106.BUS_WATCHDOG, 98, 1, True),
        (MX106.GOAL_CURRENT, 102, 2, True),
        (MX106.PROFILE_VELOCITY, 112, 4, False),
        (MX106.GOAL_POSITION, 116, 4, True),
        (MX106.PRESENT_CURRENT, 126, 2, True),
        (MX106.PRESENT_VELOCITY, 128, 4, True),
        (MX106.PRESENT_POSITION, 132, 4, True),
    ],
)
def test_issue_items_have_the_e_manual_address_size_and_sign(item, address, size, signed):
    assert (item.address, item.size, item.signed) == (address, size, signed)
    assert item.unit != ""


def test_items_do_not_overlap():
    items = MX106.items()
    for a, b in zip(items, items[1:]):
        assert a.address + a.size <= b.address, (a.name, b.name)


@pytest.mark.parametrize(
    "raw, bits, value",
    [
        (0x0000, 16, 0),
        (0x7FFF, 16, 32767),
        (0x8000, 16, -32768),
        (0xFFFF, 16, -1),
        (0xFE47, 16, -441),
        (0x7F, 8, 127),
        (0x80, 8, -128),
        (0xFF, 8, -1),
        (0x7FFFFFFF, 32, 2**31 - 1),
        (0x80000000, 32, -(2**31)),
        (0xFFFFFFFF, 32, -1),
    ],
)
def test_twos_complement_edge_values(raw, bits, value):
    assert dx.to_signed(raw, bits) == value
    assert dx.to_unsigned(value, bits) == raw


def test_report_example_is_minus_441_in_16_bits():
    # Yi 4.2.1 prints a garbled 19-bit pattern; the 16-bit word of -441 is 0xFE47 = 1111 1110 0100 0111
    assert dx.to_signed(0b1111111001000111, 16) == -441
    assert dx.amps_from_current_raw(0xFE47) == pytest.approx(-441 * 3.36e-3)


def test_out_of_range_raw_word_is_rejected_with_the_range():
    with pytest.raises(ValidationError, match=r"\[0, 65535\].*65536"):
        dx.to_signed(65536, 16)
    with pytest.raises(ValidationError, match="bits"):
        dx.to_signed(1, 12)


def test_item_encode_checks_range_and_names_the_item():
    assert MX106.GOAL_CURRENT.encode(-1) == 0xFFFF
    with pytest.raises(ValidationError, match=r"Goal Current \(address 102"):
        MX106.GOAL_CURRENT.encode(40000)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(min_value=-32768, max_value=32767))
def test_signed_16_round_trip(v):
    assert dx.to_signed(dx.to_unsigned(v, 16), 16) == v
    assert dx.decode_le(dx.encode_le(dx.to_unsigned(v, 16), 2)) == dx.to_unsigned(v, 16)


def test_tick_degree_conversions():
    assert dx.deg_from_ticks(4096) == pytest.approx(360.0)
    assert dx.deg_from_ticks(1) == pytest.approx(0.087890625)
    assert dx.ticks_from_deg(180.0) == 2048
    assert dx.ticks_from_deg(-0.04) == 0 and dx.ticks_from_deg(0.05) == 1
    assert dx.rad_from_ticks(2048) == pytest.approx(math.pi)
    assert dx.ticks_from_rad(-math.pi / 2) == -1024


def test_current_conversions_and_saturation():
    assert dx.current_raw_from_amps(1.0) == 298  # 1 A / 3.36 mA = 297.6
    assert dx.current_raw_from_amps(-1.0) == 0x10000 - 298
    assert dx.current_raw_from_amps(1e6) == 0x7FFF
    assert dx.amps_from_current_raw(0x7FFF) == pytest.approx(32767 * 3.36e-3)


def test_velocity_units():
    assert dx.rad_s_from_velocity_raw(100) == pytest.approx(22.9 * 2 * math.pi / 60)
    assert dx.velocity_raw_from_rad_s(1e-6) == 1  # a nonzero speed never rounds to 0 (0 = max speed)
    assert dx.velocity_raw_from_rad_s(-22.9 * 2 * math.pi / 60) == -100


def test_hardware_error_description():
    assert dx.describe_hardware_error(0) == "none"
    assert dx.describe_hardware_error(0x24) == "overheating error, overload error"
    assert "unknown" in dx.describe_hardware_error(0x02)
