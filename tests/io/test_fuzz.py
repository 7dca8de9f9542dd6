"""Fuzz the decoder and the framing: random bytes and mutated valid messages may be rejected (only with
trocar's IgtlError), never crash otherwise, never hang (hypothesis deadline), never allocate beyond a
bound of their input (tracemalloc peak). The parser's in-place path (bodies received into their own
buffer, CRC computed piece by piece, kept or dropped) cuts any stream, in any pieces, into the same
frames as the plain path. The CRTK codec (SENSOR and NDARRAY read as wrenches, twists and joint states) meets
the same bounds on what the decoder lets through."""

import struct
import tracemalloc

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trocar.io.igtl import (
    CrtkCodec,
    CrtkDevices,
    FrameParser,
    FramingError,
    IgtlError,
    Image,
    Message,
    NDArray,
    PointItem,
    Points,
    PolyData,
    Position,
    Sensor,
    Status,
    String,
    Transform,
    Unit,
    crc64,
    decode,
    decode_body,
    encode,
    unpack_header,
)

_T = np.eye(4)
_T[:3, 3] = [1, 2, 3]
VALID = [
    encode(Message("NeedleToTracker", Transform(_T), 12.5)),
    encode(Message("NeedleToTracker", Transform(_T), 12.5, {"TransformStatus": "OK", "Units": "mm"}, 2)),
    encode(Message("P", Position(np.array([1.0, 2, 3])), header_version=2)),
    encode(Message("Targets", Points((PointItem("a", np.zeros(3)), PointItem("b", np.ones(3)))))),
    encode(Message("S", String("ENABLED µ"), header_version=2, metadata={"k": "v"})),
    encode(Message("St", Status(1, 0, "", "ok"))),
    encode(Message("I", Image.from_array(np.arange(12, dtype=np.uint16).reshape(3, 4)))),
    encode(Message("M", PolyData.from_triangles(np.eye(3), [[0, 1, 2]]), header_version=2, metadata={"a": "b"})),
    encode(Message("arm/measured_cf", Sensor(np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3])))),
    encode(Message("arm/servo_jf", Sensor(np.array([0.5, -0.25]), Unit.parse("mN*m")), 3.0, {"CommandToken": "t"}, 2)),
    encode(Message("arm/measured_js", NDArray(np.array([[1.0, 0], [0.1, 0.0], [1, 1], [2, 3], [0, 0], [0, 0]])))),
    encode(Message("N", NDArray(np.arange(24, dtype=np.int16).reshape(2, 3, 4)), header_version=2)),
    encode(Message("C", NDArray(np.array([1 + 2j, -3j])))),
]
CRTK = CrtkCodec(
    CrtkDevices.namespace("arm", ["measured_cf", "servo_jf", "measured_js", "servo_cv", "servo_cp"]),
    joint_units=("rad", "m"),
)
MAX_BODY = 1 << 20
FUZZ = settings(
    max_examples=int(__import__("os").environ.get("TROCAR_FUZZ_EXAMPLES", "300")),
    deadline=500,
    suppress_health_check=[HealthCheck.too_slow],
)


def _bounded(fn, data: bytes):
    tracemalloc.start()
    try:
        fn(data)
    except IgtlError:
        pass
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 64 * len(data) + 256 * 1024, (peak, len(data))


def _decode_all(data: bytes):
    decode(data, max_body_bytes=MAX_BODY)


def _decode_unchecked(data: bytes):
    """Past the CRC: the type decoders see the mutated body."""
    h = unpack_header(data)
    if h.body_size > MAX_BODY or len(data) - 58 != h.body_size:
        return
    decode_body(h, memoryview(data)[58:], check_crc=False)


def _decode_crtk(data: bytes):
    """Past the CRC, then through the CRTK codec (the device names of ``VALID``'s SENSOR and NDARRAY, mutated)."""
    h = unpack_header(data)
    if h.body_size > MAX_BODY or len(data) - 58 != h.body_size:
        return
    CRTK.decode(decode_body(h, memoryview(data)[58:], check_crc=False), 1.0)


def _frame_stream(data: bytes):
    p = FrameParser(MAX_BODY)
    for i in range(0, len(data), 37):
        p.feed(data[i : i + 37])
        try:
            while (f := p.next_frame()) is not None:
                if f.header is not None:
                    try:
                        decode_body(f.header, memoryview(f.raw)[58:], check_crc=False)
                    except IgtlError:
                        pass
        except FramingError:
            return
    assert p.buffered <= 58 + MAX_BODY


@FUZZ
@given(st.binary(max_size=600))
def test_random_bytes(data):
    _bounded(_decode_all, data)
    _bounded(_frame_stream, data)


@st.composite
def mutated(draw):
    raw = bytearray(draw(st.sampled_from(VALID)))
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "set", "truncate", "extend", "u32"]))
        if op == "flip" and raw:
            i = draw(st.integers(0, len(raw) - 1))
            raw[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and raw:
            raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
        elif op == "truncate" and raw:
            del raw[draw(st.integers(0, len(raw) - 1)) :]
        elif op == "extend":
            raw += draw(st.binary(max_size=64))
        elif op == "u32" and len(raw) >= 4:
            i = draw(st.integers(0, len(raw) - 4))
            struct.pack_into(">I", raw, i, draw(st.sampled_from([0, 1, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF])))
    if draw(st.booleans()) and len(raw) >= 58:  # keep the body size consistent so the body decoders run
        struct.pack_into(">Q", raw, 42, len(raw) - 58)
    return bytes(raw)


@FUZZ
@given(mutated())
def test_mutated_valid_messages(data):
    _bounded(_decode_all, data)
    _bounded(_decode_unchecked, data)
    _bounded(_decode_crtk, data)
    _bounded(_frame_stream, data + VALID[0])


def test_a_header_announcing_4_gib_is_refused_before_the_body():
    raw = bytearray(VALID[0][:58])
    struct.pack_into(">Q", raw, 42, 4 * 1024**3)
    p = FrameParser()
    p.feed(bytes(raw))
    try:
        p.next_frame()
    except FramingError as exc:
        assert "4294967296" in str(exc)
    else:
        raise AssertionError("a 4 GiB body was not refused")


def _frames(data: bytes, pieces: list[int], **kw) -> list:
    """Every frame of ``data`` fed in ``pieces`` (cycled); after a FramingError, the string 'framing'."""
    p = FrameParser(MAX_BODY, **kw)
    out, i, k = [], 0, 0
    while i < len(data):
        n = pieces[k % len(pieces)]
        k += 1
        view = p.receive_buffer(n)
        if view is not None and k % 2:  # the endpoint's recv_into path (every other piece: feed, which may overrun)
            m = min(len(view), len(data) - i)
            view[:m] = data[i : i + m]
            p.received(m)
        else:
            m = n
            p.feed(data[i : i + m])
        i += m
        try:
            while (f := p.next_frame()) is not None:
                out.append(f)
        except FramingError:
            return [*out, "framing"]
    assert p.buffered <= 58 + MAX_BODY
    return out


@FUZZ
@given(
    st.lists(st.one_of(st.sampled_from(VALID), mutated()), min_size=1, max_size=6),
    st.lists(st.integers(1, 200), min_size=1, max_size=5),
    st.integers(0, 64),
    st.booleans(),
)
def test_in_place_bodies_frame_like_the_plain_path(messages, pieces, direct_bytes, keep):
    data = b"".join(messages)
    ref = _frames(data, [len(data)], direct_bytes=1 << 30)
    got = _frames(data, pieces, direct_bytes=direct_bytes, keep_bodies=keep)
    assert len(got) == len(ref)
    for a, b in zip(ref, got):
        if a == "framing":
            assert b == "framing"
            continue
        assert (a.header, type(a.error), str(a.error)) == (b.header, type(b.error), str(b.error))
        if b.body_crc is None:
            assert bytes(b.raw) == a.raw
        else:  # received in place: the CRC of exactly the body, computed as it arrived
            assert b.body_crc == crc64(memoryview(a.raw)[58:])
            assert bytes(b.raw) == (a.raw if keep else a.raw[:58])
