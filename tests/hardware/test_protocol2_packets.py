"""Protocol 2.0 packet codec against the e-Manual examples and dynamixel-sdk's own code."""

from dynamixel_sdk import PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from trocar.hardware import _protocol2 as p2

SDK = PacketHandler(2.0)


def test_ping_packet_matches_e_manual_example():
    # e-Manual, Protocol 2.0, Ping example: ID 1 -> FF FF FD 00 01 03 00 01 19 4E
    assert p2.build_packet(1, p2.INST_PING) == bytes.fromhex("FFFFFD000103000119 4E".replace(" ", ""))


def test_read_packet_matches_e_manual_example():
    # Read of Present Position (132, 4 bytes) of ID 1: FF FF FD 00 01 07 00 02 84 00 04 00 1D 15
    pkt = p2.build_packet(1, p2.INST_READ, bytes([0x84, 0x00, 0x04, 0x00]))
    assert pkt == bytes.fromhex("FFFFFD0001070002840004001D15")


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.binary(min_size=1, max_size=64))
def test_crc_equals_sdk_update_crc(data):
    assert p2.crc16(data) == SDK.updateCRC(0, list(data), len(data))


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x12]), min_size=0, max_size=30))
def test_stuffing_round_trips_and_matches_sdk(params):
    body = bytes([p2.INST_WRITE] + params)
    stuffed = p2.stuff(body)
    assert p2.unstuff(stuffed) == body
    assert b"\xff\xff\xfd\xfd" in stuffed or b"\xff\xff\xfd" not in body
    # the SDK stuffs a full packet in place
    length = len(body) + 2
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 1, length & 0xFF, length >> 8] + list(body) + [0, 0]
    out = SDK.addStuffing(pkt)
    n = out[5] | out[6] << 8
    assert bytes(out[7 : 7 + n - 2]) == stuffed


def test_parser_handles_garbage_split_feeds_and_bad_crc():
    a = p2.build_status(1, 0, bytes([0xFF, 0xFF, 0xFD, 0x10]))
    b = bytearray(p2.build_packet(1, p2.INST_PING))
    b[-1] ^= 0x01
    stream = b"\x00\x12\xff" + a + bytes(b)
    parser = p2.PacketParser()
    got = []
    for i in range(0, len(stream), 3):
        got += parser.feed(stream[i : i + 3])
    assert [(g.instruction, g.crc_ok) for g in got] == [(p2.INST_STATUS, True), (p2.INST_PING, False)]
    assert got[0].params == bytes([0, 0xFF, 0xFF, 0xFD, 0x10])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.lists(
        st.tuples(st.integers(0, 252), st.sampled_from([1, 2, 3, 0x55]), st.binary(max_size=20)), min_size=1, max_size=5
    )
)
def test_parser_round_trips_any_packet_sequence(packets):
    stream = b"".join(p2.build_packet(i, inst, prm) for i, inst, prm in packets)
    got = p2.PacketParser().feed(stream)
    assert [(g.dxl_id, g.instruction, g.params, g.crc_ok) for g in got] == [
        (i, inst, prm, True) for i, inst, prm in packets
    ]
