"""An independent CRC-8 for the tests, written from the definition, not from berthil's code."""

from __future__ import annotations


def crc8_bitwise(data: bytes) -> int:
    """CRC-8 SAE-J1850 bit by bit (poly 0x1D, init 0xFF, final xor 0xFF)."""
    register = 0xFF
    for byte in data:
        register ^= byte
        for _ in range(8):
            carry = register & 0x80
            register = (register << 1) & 0xFF
            if carry:
                register ^= 0x1D
    return register ^ 0xFF
