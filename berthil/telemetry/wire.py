"""The byte stream from the control loop to the telemetry process (a pipe).

A stream of records, each ``kind (u8) | length (u32) | t_s (f64) | payload``
(little-endian). Drives, truth and event payloads are the final JSON bytes of their
message. The two records of every cycle are binary, so the loop spends no time on JSON
(the telemetry process builds it):

* a control record is one :class:`ControlCodec` struct: the fields of
  :class:`~berthil.telemetry.schemas.ControlSample` in declaration order, floats as
  f64, ``saturated`` as bools, ``state`` as a Pascal string;
* a frames record packs CAN frames as fixed-size entries ``t_s (f64) | id (u32) | flags
  (u8, bit 0 = rx) | dlc (u8) | data (8 bytes, zero-padded)``: classic CAN, up to 8 data
  bytes.

Pure: stdlib only.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from enum import IntEnum

HEADER = struct.Struct("<BId")
FRAME = struct.Struct("<dIBB8s")
"""One CAN frame of a frames record (fixed size: data padded to 8 bytes)."""
MAX_DLC = 8
STATE_BYTES = 31
"""Longest state name in a control record (UTF-8 bytes)."""

CONTROL_VECTORS: tuple[tuple[str, int | None], ...] = (
    ("q_rad", None),
    ("v_rad_s", None),
    ("x_m", 3),
    ("x_r_m", 3),
    ("x_d_m", 3),
    ("f_ext_n", 3),
    ("tau_measured_n_m", None),
    ("tau_gravity_n_m", None),
    ("current_ma", None),
    ("applied_current_ma", None),
    ("current_limit_ma", None),
)
"""Float vectors of a control record, in order, with their length (None: one per joint)."""
CONTROL_FLAGS = "saturated"
"""The per-joint bool vector (after the float vectors)."""
CONTROL_SCALARS = ("c", "dz", "f_hat_norm", "a_hat_norm", "b_hat_norm", "k_hat_norm",
                   "lateness_s")  # fmt: skip
"""Float scalars of a control record (after the flags)."""
CONTROL_FIELDS = ("cycle", "t_s", "state", *(n for n, _ in CONTROL_VECTORS), CONTROL_FLAGS,
                  *CONTROL_SCALARS)  # fmt: skip
"""Every field of a control record, in order (the fields of ControlSample)."""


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


class ControlCodec:
    """The binary control record of an arm with ``n_joints`` joints.

    ``struct``'s fields: ``cycle`` (i64), ``t_s`` (f64), ``state`` (Pascal string of at
    most :data:`STATE_BYTES` bytes), the :data:`CONTROL_VECTORS` (f64 each), ``saturated``
    (``n_joints`` bools), the :data:`CONTROL_SCALARS` (f64).
    """

    def __init__(self, n_joints: int) -> None:
        if n_joints < 1:
            raise ValueError(f"a control record needs at least one joint, got {n_joints}")
        self.n_joints = n_joints
        self.sizes = tuple(n_joints if size is None else size for _, size in CONTROL_VECTORS)
        floats = sum(self.sizes)
        self.struct = struct.Struct(
            f"<qd{STATE_BYTES + 1}p{floats}d{n_joints}?{len(CONTROL_SCALARS)}d"
        )
        self.values = 3 + floats + n_joints + len(CONTROL_SCALARS)
        """Number of values :meth:`struct.pack <struct.Struct.pack>` takes."""
        self.record = struct.Struct(HEADER.format + self.struct.format[1:])
        """Header and payload in one: ``record.pack(Kind.CONTROL, struct.size, t_s, *values)``
        is a whole control record."""

    def unpack(self, payload: bytes) -> dict[str, object]:
        """The fields of one control record by name (vectors as lists)."""
        v = self.struct.unpack(payload)
        out: dict[str, object] = {"cycle": v[0], "t_s": v[1], "state": v[2].decode()}
        i = 3
        for (name, _), size in zip(CONTROL_VECTORS, self.sizes, strict=True):
            out[name] = list(v[i : i + size])
            i += size
        out[CONTROL_FLAGS] = list(v[i : i + self.n_joints])
        i += self.n_joints
        for name in CONTROL_SCALARS:
            out[name] = v[i]
            i += 1
        return out


def record(kind: Kind, payload: bytes, t_s: float = 0.0) -> bytes:
    """One record."""
    return HEADER.pack(kind, len(payload), t_s) + payload


def unpack_frames(payload: bytes) -> Iterator[tuple[float, int, bytes, bool]]:
    """The frames of a frames payload, in order (a frame sent with more than 8 data bytes
    comes back with its 8 first bytes padded to its dlc with zeros: its length tells)."""
    for t, fid, flags, dlc, data in FRAME.iter_unpack(payload):
        yield t, fid, data[:dlc] if dlc <= MAX_DLC else data.ljust(dlc, b"\0"), bool(flags & 1)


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


__all__ = [
    "CONTROL_FIELDS",
    "CONTROL_FLAGS",
    "CONTROL_SCALARS",
    "CONTROL_VECTORS",
    "FRAME",
    "HEADER",
    "MAX_DLC",
    "SAMPLE_KINDS",
    "STATE_BYTES",
    "ControlCodec",
    "Kind",
    "RecordReader",
    "record",
    "unpack_frames",
]
