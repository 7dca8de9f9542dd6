"""SENSOR, NDARRAY and the 64-bit unit: bytes as the specification lays them out (igtl_sensor.h, igtl_ndarray.h,
igtl_unit.c), round trips of every scalar type, and every malformed body refused with a message naming what."""

import struct

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.io.igtl import (
    CONTENT_TYPES,
    DEFAULT_MAX_BODY_BYTES,
    NDARRAY_TYPES,
    FramingError,
    MalformedBodyError,
    Message,
    NDArray,
    Sensor,
    Unit,
    crc64,
    decode,
    encode,
)


def _with_body(raw: bytes, body: bytes) -> bytes:
    """``raw``'s header over a new body (size and CRC-64 set)."""
    head = bytearray(raw[:58])
    struct.pack_into(">QQ", head, 42, len(body), crc64(body))
    return bytes(head) + body


def _unit_pack(prefix: int, slots) -> int:
    """igtl_unit_pack, transcribed: prefix << 60, slot i's unit << (10 (5 - i) + 4) and 4-bit exponent << 10 (5 - i)."""
    code = prefix << 60
    for i, (u, e) in enumerate(slots):
        code |= u << (10 * (5 - i) + 4) | (e & 0x0F) << (10 * (5 - i))
    return code


def test_both_types_are_registered():
    assert CONTENT_TYPES["SENSOR"] is Sensor and CONTENT_TYPES["NDARRAY"] is NDArray


@pytest.mark.parametrize(
    "text, prefix, slots",
    [
        ("", 0, []),
        ("N", 0, [(11, 1)]),
        ("N*m", 0, [(11, 1), (1, 1)]),
        ("mN*m", 11, [(11, 1), (1, 1)]),
        ("rad", 0, [(8, 1)]),
        ("m/s^2", 0, [(1, 1), (3, -2)]),
        ("1/s", 0, [(3, -1)]),
        ("mm", 11, [(1, 1)]),
        ("kg", 3, [(2, 1)]),
        ("ohm", 0, [(18, 1)]),
        ("Sv", 0, [(27, 1)]),
    ],
)
def test_unit_codes_are_igtl_unit_pack(text, prefix, slots):
    u = Unit.parse(text)
    assert u.code == _unit_pack(prefix, slots)
    assert Unit.from_code(u.code) == u and str(u) == text


def test_unit_meaning_and_equivalence():
    assert Unit.parse("mm").scale == 1e-3 and Unit.parse("kN").scale == 1e3 and Unit().scale == 1.0
    assert Unit.parse("N*m").equivalent(Unit.parse("m*N")) and not Unit.parse("N*m").equivalent(Unit.parse("N"))
    assert not Unit.parse("mm").equivalent(Unit.parse("m"))  # the prefix counts
    assert Unit.parse("m^2*m^-1").equivalent(Unit.parse("m"))
    assert str(Unit.parse("rad / s")) == "rad/s"


@pytest.mark.parametrize(
    "text, match",
    [
        ("m*mm", "one prefix, on the whole unit"),
        ("1/ms", "one prefix, on the whole unit"),
        ("furlong", "unit symbols"),
        ("m^8", r"exponent of 'm' an integer in \[-7, 7\]"),
        ("N^0", "not 0"),
        ("m*m*m*m*m*m*m", "at most 6 unit factors"),
        ("N**m", "cannot read ''"),
    ],
)
def test_bad_unit_text_is_refused(text, match):
    with pytest.raises(ValidationError, match=match):
        Unit.parse(text)


@pytest.mark.parametrize(
    "code, match",
    [
        (8 << 60 | _unit_pack(0, [(1, 1)]), "prefix code"),
        (_unit_pack(0, [(28, 1)]), "unit code in 1-27 in slot 0"),
        (_unit_pack(0, [(11, 1), (1, -8)]), r"exponent in \[-7, 7\], not 0, in slot 1"),
        (_unit_pack(0, [(0, 3)]), "exponent 0 in the empty unit slot 0"),
        (_unit_pack(0, [(11, 0)]), "not 0, in slot 0"),
        (11 << 60, "a unit for the prefix"),
    ],
)
def test_undefined_unit_codes_are_malformed(code, match):
    with pytest.raises(MalformedBodyError, match=match):
        Unit.from_code(code)


def test_sensor_bytes_are_the_specification_layout():
    values = np.array([1.5, -2.25, 1e-300, 3.0])
    raw = encode(Message("haptic/servo_jf", Sensor(values, Unit.parse("N*m"), status=9)))
    body = raw[58:]
    assert raw[2:14] == b"SENSOR\0\0\0\0\0\0" and len(body) == 10 + 8 * 4
    assert struct.unpack(">BBQ4d", body) == (4, 9, _unit_pack(0, [(11, 1), (1, 1)]), *values)
    m = decode(raw).content
    assert m.values.tolist() == values.tolist() and m.unit == Unit.parse("N*m") and m.status == 9
    assert m.values.dtype == np.float64 and not m.values.flags.writeable
    assert decode(encode(Message("S", Sensor(np.zeros(0))))).content.values.shape == (0,)
    assert decode(encode(Message("S", Sensor(np.arange(255.0))))).content.values[-1] == 254.0


@pytest.mark.parametrize(
    "body, match",
    [
        (b"\x01\x00\x00\x00", "at least 10 bytes"),
        (struct.pack(">BBQ", 3, 0, 0) + b"\0" * 16, "larray 3 float64 values in 34 bytes, got 26"),
        (struct.pack(">BBQ", 1, 0, 0) + b"\0" * 16, "larray 1 float64 values in 18 bytes, got 26"),
        (struct.pack(">BBQd", 1, 0, 0, float("nan")), "finite SENSOR values"),
        (struct.pack(">BBQd", 1, 0, 8 << 60 | 1 << 54, 1.0), "prefix code"),
    ],
)
def test_malformed_sensor_bodies(body, match):
    raw = _with_body(encode(Message("S", Sensor(np.zeros(1)))), body)
    with pytest.raises(MalformedBodyError, match=match):
        decode(raw)


def test_sensor_encode_validates():
    with pytest.raises(ValidationError, match="at most 255 SENSOR values"):
        Sensor(np.zeros(256)).pack()
    with pytest.raises(ValidationError, match="values to be finite"):
        Sensor(np.array([np.inf])).pack()
    with pytest.raises(ValidationError, match=r"values with shape \(N,\)"):
        Sensor(np.zeros((2, 3))).pack()
    with pytest.raises(ValidationError, match="status in"):
        Sensor(np.zeros(1), status=256).pack()
    with pytest.raises(ValidationError, match="trocar.io.igtl.Unit"):
        Sensor(np.zeros(1), unit="N").pack()


def test_ndarray_bytes_are_the_specification_layout():
    a = np.arange(6.0).reshape(2, 3) / 8
    raw = encode(Message("arm/measured_js", NDArray(a)))
    body = raw[58:]
    assert raw[2:14] == b"NDARRAY\0\0\0\0\0"
    assert struct.unpack(">BBHH6d", body) == (11, 2, 2, 3, *a.ravel())  # row-major: the last index fastest


@pytest.mark.parametrize("code", sorted(NDARRAY_TYPES))
@pytest.mark.parametrize("order", ["<", ">"])
def test_every_scalar_type_round_trips_from_either_byte_order(code, order):
    dt = NDARRAY_TYPES[code].newbyteorder(order)
    a = (np.arange(2 * 3 * 4) % 100).astype(dt).reshape(2, 3, 4)
    if dt.kind == "c":
        a = a + 1j * a[::-1]
    m = decode(encode(Message("A", NDArray(a)))).content
    assert m.scalar_type == code and m.array.shape == (2, 3, 4) and m.array.dtype.byteorder in (">", "|")
    np.testing.assert_array_equal(m.array, a)
    assert not m.array.flags.writeable  # a view of the received body


def test_ndarray_of_dimension_zero_and_of_zero_elements():
    assert decode(encode(Message("A", NDArray(np.array(2.5))))).content.array.shape == ()
    assert decode(encode(Message("A", NDArray(np.zeros((0, 4), np.uint8))))).content.array.shape == (0, 4)


@pytest.mark.parametrize(
    "body, match",
    [
        (b"\x0b", "at least 2 bytes"),
        (b"\x0c\x01\x00\x01\x00", r"scalar type in \[2, 3, 4, 5, 6, 7, 10, 11, 13\], got 12"),
        (b"\x0b\x03\x00\x01", r"dim 3 to hold 3 u16 sizes \(8 bytes\), got 4"),
        (b"\x0b\x01\x00\x02" + b"\0" * 8, r"16 data bytes for an NDARRAY of shape \(2,\)"),
        # 255 dimensions of 65535 elements in a few bytes: counted in Python integers, nothing allocated
        (b"\x0d\xff" + b"\xff\xff" * 255 + b"\0" * 16, "data bytes for an NDARRAY of shape"),
    ],
)
def test_malformed_ndarray_bodies(body, match):
    raw = _with_body(encode(Message("A", NDArray(np.zeros(1)))), body)
    with pytest.raises(MalformedBodyError, match=match):
        decode(raw)


def test_ndarray_encode_validates_and_decode_is_bounded():
    with pytest.raises(ValidationError, match="dtype in"):
        NDArray(np.zeros(3, dtype=bool)).pack()
    with pytest.raises(ValidationError, match="at most 65535 elements"):
        NDArray(np.zeros((65536,), np.uint8)).pack()
    one = np.zeros(1)
    deep = _with_body(encode(Message("A", NDArray(one))), b"\x0b\x64" + b"\x00\x01" * 100 + b"\0" * 8)
    with pytest.raises(MalformedBodyError, match="dim 100 .numpy's limit"):  # valid on the wire, not in numpy
        decode(deep)
    head = bytearray(encode(Message("A", NDArray(np.zeros(1))))[:58])
    struct.pack_into(">Q", head, 42, DEFAULT_MAX_BODY_BYTES + 1)
    with pytest.raises(FramingError, match="at most 67108864 bytes"):
        decode(bytes(head) + b"\0" * 16)
