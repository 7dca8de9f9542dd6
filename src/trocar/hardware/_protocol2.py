"""Dynamixel Protocol 2.0 packets (pure): CRC-16, byte stuffing, instruction and status packets.

Packet layout (ROBOTIS e-Manual, *Protocol 2.0*)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H

``LEN`` counts the bytes after itself (instruction, parameters, CRC), after byte stuffing.
Status packets use ``INST = 0x55`` followed by an ERROR byte. Byte stuffing: wherever the
sequence ``FF FF FD`` occurs inside instruction/parameters, an extra ``FD`` is inserted.
The CRC is CRC-16 with polynomial 0x8005, initial value 0, no reflection (the table is the
one printed in the e-Manual and in dynamixel-sdk's ``updateCRC``), computed over the
stuffed packet from the first header byte up to the last parameter byte.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_STATUS = 0x55
BROADCAST_ID = 0xFE

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ERRBIT_ALERT = 0x80


def _make_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _make_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16 (poly 0x8005, init 0) of ``data``, as Protocol 2.0 uses it."""
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` of ``body`` (instruction + parameters).

    Equivalent to dynamixel-sdk's ``addStuffing``: the sequence cannot start in the header or
    length bytes (the length never has two ``FF`` bytes), so scanning the body alone suffices.
    """
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the ``FD`` inserted after each ``FF FF FD`` (inverse of :func:`stuff`)."""
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF and i + 1 < n and body[i + 1] == 0xFD:
            i += 1  # skip the stuffed FD
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete stuffed packet with CRC."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([dxl_id & 0xFF, length & 0xFF, (length >> 8) & 0xFF])
    pkt = head + body
    c = crc16(pkt)
    return pkt + bytes([c & 0xFF, c >> 8])


def build_status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55, ERROR byte, parameters)."""
    return build_packet(dxl_id, INST_STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """A received packet after unstuffing: id, instruction, parameters, CRC check."""

    dxl_id: int
    instruction: int
    params: bytes
    crc_ok: bool


class PacketParser:
    """Incremental parser of a byte stream into :class:`Packet` objects.

    Feed bytes with :meth:`feed`; it returns every complete packet found (packets with a bad
    CRC are returned with ``crc_ok=False`` so a device can answer with a CRC error or drop
    them). Garbage before a header is discarded.
    """

    MAX_LENGTH = 1024

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        self._buf.extend(data)
        out: list[Packet] = []
        buf = self._buf
        while True:
            idx = buf.find(b"\xff\xff\xfd")
            if idx < 0:
                # keep a possible partial header
                keep = 2 if buf.endswith(b"\xff\xff") else (1 if buf.endswith(b"\xff") else 0)
                del buf[: len(buf) - keep]
                break
            if idx > 0:
                del buf[:idx]
            if len(buf) < 7:
                break
            if buf[3] != 0x00:
                del buf[0]
                continue
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > self.MAX_LENGTH:
                del buf[0]
                continue
            total = 7 + length
            if len(buf) < total:
                break
            pkt = bytes(buf[:total])
            del buf[:total]
            crc_rx = pkt[-2] | (pkt[-1] << 8)
            crc_ok = crc16(pkt[:-2]) == crc_rx
            body = unstuff(pkt[7:-2])
            out.append(Packet(pkt[4], body[0], bytes(body[1:]), crc_ok))
        return out
