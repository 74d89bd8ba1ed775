"""CRC-8 SAE-J1850 and the end-to-end (E2E) check of the BERT II drive frames.

The protection follows the style of AUTOSAR E2E profile 11: a CRC-8 SAE-J1850
(polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection) computed
over the 2-byte *data ID* (low byte first, then high byte) followed by the
frame's data bytes without the CRC byte. The data ID is the frame's 11-bit
COB-ID, so a frame that arrives under another node's id fails its CRC.

The CRC is table driven (one 256-entry table). Because the data ID of a COB-ID
never changes, :func:`e2e_seed` gives the CRC register after the two data-ID
bytes; the codec keeps one seed per COB-ID and starts every frame from it.

Pure module: stdlib only.
"""

from __future__ import annotations

from collections.abc import Iterable

CRC8_POLY: int = 0x1D
"""Generator polynomial x^8 + x^4 + x^3 + x^2 + 1 (normal form, MSB first)."""
CRC8_INIT: int = 0xFF
"""Initial register value."""
CRC8_XOR_OUT: int = 0xFF
"""Value XORed into the register at the end."""


def _build_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ CRC8_POLY) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table.append(reg)
    return tuple(table)


CRC8_TABLE: tuple[int, ...] = _build_table()
"""Byte-wise lookup table: ``register = CRC8_TABLE[register ^ byte]``."""

CRC8_RESIDUE: int = CRC8_TABLE[CRC8_XOR_OUT]
"""Register value after feeding a frame *including* its correct CRC byte.

If the register after the protected bytes is ``r``, the sent CRC is
``r ^ 0xFF`` and one more table step gives ``CRC8_TABLE[r ^ r ^ 0xFF]``,
independent of the data. A decoder can therefore run the table over the whole
frame and compare with this constant instead of slicing the CRC byte off.
"""


def crc8_update(register: int, data: Iterable[int]) -> int:
    """Feed ``data`` into a CRC-8 SAE-J1850 register, without the final XOR.

    Args:
        register: current register value [0..255].
        data: bytes to feed (``bytes``, ``bytearray``, ``memoryview`` or ints 0..255).

    Returns:
        The new register value [0..255].
    """
    table = CRC8_TABLE
    for byte in data:
        register = table[register ^ byte]
    return register


def crc8_sae_j1850(data: Iterable[int]) -> int:
    """CRC-8 SAE-J1850 of ``data`` (init 0xFF, final XOR 0xFF); ``b"123456789"`` gives 0x4B."""
    return crc8_update(CRC8_INIT, data) ^ CRC8_XOR_OUT


def e2e_seed(data_id: int) -> int:
    """CRC register after the 2-byte data ID (low byte, then high byte), before the data.

    Args:
        data_id: the data ID [0..0xFFFF]; for berthil frames, the COB-ID.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID must be in 0..0xFFFF, got {data_id!r}")
    table = CRC8_TABLE
    return table[table[CRC8_INIT ^ (data_id & 0xFF)] ^ (data_id >> 8)]


_SEEDS: tuple[int, ...] = tuple(e2e_seed(cob_id) for cob_id in range(0x800))
"""Seed per 11-bit COB-ID, computed once at import."""


def e2e_seed_for_cob_id(cob_id: int) -> int:
    """Precomputed :func:`e2e_seed` of an 11-bit COB-ID [0..0x7FF]."""
    if not 0 <= cob_id <= 0x7FF:
        raise ValueError(f"COB-ID must be in 0..0x7FF, got {cob_id!r}")
    return _SEEDS[cob_id]


def e2e_crc8(data_id: int, payload: Iterable[int]) -> int:
    """E2E CRC-8 of a frame: over the data ID (low, high byte) and then ``payload``.

    Args:
        data_id: the data ID [0..0xFFFF]; for berthil frames, the COB-ID.
        payload: the frame's data bytes without the CRC byte.

    Returns:
        The CRC byte to send [0..255].
    """
    return crc8_update(e2e_seed(data_id), payload) ^ CRC8_XOR_OUT
