"""CRC-16/CCITT-FALSE and the bit writer and reader of the frame."""

from __future__ import annotations

import binascii

from shoal.errors import DecodeError


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    Examples
    --------
    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    return binascii.crc_hqx(data, 0xFFFF)


class _BitWriter:
    __slots__ = ("acc", "n")

    def __init__(self) -> None:
        self.acc = 0
        self.n = 0

    def put(self, value: int, bits: int) -> None:
        self.acc = (self.acc << bits) | value
        self.n += bits

    def to_bytes(self) -> bytes:
        pad = -self.n % 8
        return (self.acc << pad).to_bytes((self.n + pad) // 8, "big")


class _BitReader:
    __slots__ = ("acc", "n", "pos")

    def __init__(self, data: bytes) -> None:
        self.acc = int.from_bytes(data, "big")
        self.n = 8 * len(data)
        self.pos = 0

    def get(self, bits: int, name: str) -> int:
        if self.pos + bits > self.n:
            raise DecodeError(f"frame truncated: field '{name}' needs bits {self.pos}..{self.pos + bits - 1} "
                              f"but the payload has {self.n} bits")
        self.pos += bits
        return (self.acc >> (self.n - self.pos)) & ((1 << bits) - 1)
