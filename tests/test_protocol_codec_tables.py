"""The codec's table-driven decoding against the frame layout, value by value."""

from __future__ import annotations

import pytest
from crc_reference import crc8_bitwise

from berthil.errors import ProtocolError
from berthil.protocol import codec
from berthil.protocol.codec import RejectReason


def with_crc(cob_id: int, payload: bytes) -> bytes:
    """``payload`` and its E2E CRC-8 (bitwise reference, seeded by the COB-ID)."""
    return payload + bytes((crc8_bitwise(bytes((cob_id & 0xFF, cob_id >> 8)) + payload),))


def test_rpdo1_byte_2_every_value() -> None:
    """Control bits 16..19 and alive counter 20..23; enable operation (bit 16) without
    switch on (bit 19) is refused as malformed, every other value decodes."""
    for node in (1, 4, 127):
        cob_id = 0x200 + node
        for byte2 in range(256):
            frame = with_crc(cob_id, bytes((0x34, 0x12, byte2)))
            if byte2 & 0x09 == 0x01:
                with pytest.raises(ProtocolError, match="without switch on") as info:
                    codec.decode_command(node, frame)
                assert info.value.reason is RejectReason.MALFORMED
            else:
                assert codec.decode_command(node, frame) == (0x1234, byte2 & 0xF, byte2 >> 4)


def test_rpdo1_current_every_high_byte() -> None:
    """Bytes 0..1: the current as a little-endian INT16, both signs, every high byte."""
    for high in range(256):
        for low in (0x00, 0x01, 0x7F, 0x80, 0xFF):
            frame = with_crc(0x201, bytes((low, high, 0x08)))
            expected = int.from_bytes(bytes((low, high)), "little", signed=True)
            assert codec.decode_command(1, frame).current_ma == expected
