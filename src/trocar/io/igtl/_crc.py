"""CRC-64 of OpenIGTLink bodies: ECMA-182 polynomial, MSB first, initial value 0, no final XOR.

The OpenIGTLink specification (``igtl_util.c``, ``crc64``) uses the ECMA-182 generator
``x^64 + x^62 + x^57 + x^55 + x^54 + x^53 + x^52 + x^47 + x^46 + x^45 + x^40 + x^39 + x^38 + x^37
+ x^35 + x^33 + x^32 + x^31 + x^29 + x^27 + x^24 + x^23 + x^22 + x^21 + x^19 + x^17 + x^13 + x^12
+ x^10 + x^9 + x^7 + x^4 + x + 1`` = ``0x42F0E1EBA9EA3693`` (without the x^64 term), not reflected,
register starting at 0 and not inverted at the end (pyigtl's ``crcmod.mkCrcFun(0x142F0E1EBA9EA3693,
rev=False, initCrc=0, xorOut=0)`` is the same function). Check value: ``crc64(b"123456789") =
0x6C40DF5F0B497347`` (the catalogued CRC-64/ECMA-182 check).

:func:`crc64` is compiled with numba and reads 8 bytes per step ("slicing by 8"): with ``T_0`` the
byte table (``T_0[i]`` = CRC of the byte ``i``) and ``T_k[i] = (T_{k-1}[i] << 8) ^ T_0[T_{k-1}[i] >> 56]``
(the CRC of byte ``i`` followed by ``k`` zero bytes), XOR-ing the next 8 bytes (big-endian) into the
register ``x`` gives ``crc' = T_7[x_0] ^ T_6[x_1] ^ ... ^ T_0[x_7]`` (``x_0`` its most significant byte);
the tail is processed a byte at a time. :func:`crc64_reference` is the bitwise definition in plain
Python (slow; for tests).
"""

from __future__ import annotations

import numpy as np
from numba import njit

POLY_ECMA182 = 0x42F0E1EBA9EA3693
_MASK = (1 << 64) - 1


def crc64_reference(data: bytes, crc: int = 0) -> int:
    """Bitwise CRC-64/ECMA-182 (the definition; about a microsecond per byte)."""
    for byte in bytes(data):
        crc ^= byte << 56
        for _ in range(8):
            crc = ((crc << 1) ^ POLY_ECMA182) & _MASK if crc & (1 << 63) else (crc << 1) & _MASK
    return crc


def _tables() -> np.ndarray:
    t = np.zeros((8, 256), dtype=np.uint64)
    for i in range(256):
        c = i << 56
        for _ in range(8):
            c = ((c << 1) ^ POLY_ECMA182) & _MASK if c & (1 << 63) else (c << 1) & _MASK
        t[0, i] = c
    for k in range(1, 8):
        for i in range(256):
            prev = int(t[k - 1, i])
            t[k, i] = ((prev << 8) & _MASK) ^ int(t[0, prev >> 56])
    t.setflags(write=False)
    return t


_T = _tables()


@njit(cache=True, nogil=True)
def _crc64_kernel(buf, crc, T):  # pragma: no cover - numba
    n = buf.shape[0]
    i = 0
    m8 = np.uint64(0xFF)
    s8 = np.uint64(8)
    s56 = np.uint64(56)
    while i + 8 <= n:
        w = np.uint64(0)
        for j in range(8):
            w = (w << s8) | np.uint64(buf[i + j])
        x = crc ^ w
        crc = (
            T[7, (x >> np.uint64(56)) & m8]
            ^ T[6, (x >> np.uint64(48)) & m8]
            ^ T[5, (x >> np.uint64(40)) & m8]
            ^ T[4, (x >> np.uint64(32)) & m8]
            ^ T[3, (x >> np.uint64(24)) & m8]
            ^ T[2, (x >> np.uint64(16)) & m8]
            ^ T[1, (x >> s8) & m8]
            ^ T[0, x & m8]
        )
        i += 8
    while i < n:
        crc = T[0, ((crc >> s56) ^ np.uint64(buf[i])) & m8] ^ (crc << s8)
        i += 1
    return crc


def crc64(data, crc: int = 0) -> int:
    """CRC-64/ECMA-182 of ``data`` (bytes, bytearray, memoryview or uint8 array), continuing from ``crc``."""
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    return int(_crc64_kernel(buf, np.uint64(crc), _T))


def warm_up() -> None:
    """Load the compiled kernel now (its first call in a process costs ~0.5 s of numba start-up), for
    read-only and writable buffers, so that the first received message is not delayed by it."""
    crc64(b"")
    crc64(bytearray(1))
