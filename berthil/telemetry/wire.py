"""The byte stream from the control loop to the telemetry process (a pipe).

A stream of records, each ``kind (u8) | length (u32) | t_s (f64) | payload``
(little-endian). Sample payloads are the final JSON bytes of their message; a frames
record packs CAN frames as ``t_s (f64) | id (u32) | flags (u8, bit 0 = rx) | dlc (u8) |
data[dlc]``. Pure: stdlib only.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from enum import IntEnum

HEADER = struct.Struct("<BId")
FRAME = struct.Struct("<dIBB")


class Kind(IntEnum):
    CONTROL = 1
    DRIVES = 2
    TRUTH = 3
    EVENT = 4
    FRAMES = 5
    START = 10
    WAIT_SUBSCRIBER = 11
    CLOSE = 12
    SESSION_INFO = 13


SAMPLE_KINDS = frozenset({Kind.CONTROL, Kind.DRIVES, Kind.TRUTH, Kind.EVENT})


def record(kind: Kind, payload: bytes, t_s: float = 0.0) -> bytes:
    """One record."""
    return HEADER.pack(kind, len(payload), t_s) + payload


def pack_frames(frames: list[tuple[float, int, bytes, bool]]) -> bytes:
    """Pack ``(timestamp_s, arbitration_id, data, is_rx)`` tuples into a frames payload."""
    pack = FRAME.pack
    return b"".join([pack(t, i, 1 if rx else 0, len(d)) + d for t, i, d, rx in frames])


def unpack_frames(payload: bytes) -> Iterator[tuple[float, int, bytes, bool]]:
    """The frames of a frames payload, in order."""
    off = 0
    size = FRAME.size
    unpack_from = FRAME.unpack_from
    end = len(payload)
    while off < end:
        t, fid, flags, dlc = unpack_from(payload, off)
        off += size
        yield t, fid, payload[off : off + dlc], bool(flags & 1)
        off += dlc


class RecordReader:
    """Splits a byte stream into records (feed it whatever ``read`` returned)."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> Iterator[tuple[Kind, float, bytes]]:
        buf = self._buf
        buf += data
        off = 0
        hsize = HEADER.size
        while len(buf) - off >= hsize:
            kind, length, t_s = HEADER.unpack_from(buf, off)
            if len(buf) - off - hsize < length:
                break
            start = off + hsize
            yield Kind(kind), t_s, bytes(buf[start : start + length])
            off = start + length
        del buf[:off]

    @property
    def pending(self) -> int:
        """Bytes of an incomplete record held back."""
        return len(self._buf)


__all__ = ["FRAME", "HEADER", "SAMPLE_KINDS", "Kind", "RecordReader", "pack_frames", "record"]
