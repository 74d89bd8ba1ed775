"""CiA 301 COB-IDs of the BERT II drive bus (classic CAN 2.0A, 11-bit identifiers).

=================  ===============  ===========================================
frame              COB-ID           direction
=================  ===============  ===========================================
NMT                0x000            master -> all drives
SYNC               0x080            master -> all drives
EMCY               0x080 + node     drive -> master
TPDO1 fast fb.     0x180 + node     drive -> master, every SYNC
RPDO1 command      0x200 + node     master -> drive
TPDO2 slow fb.     0x280 + node     drive -> master, every N-th SYNC
SDO response       0x580 + node     drive -> master (SDO server transmit)
SDO request        0x600 + node     master -> drive (SDO server receive)
heartbeat          0x700 + node     drive -> master
=================  ===============  ===========================================

Node ids are 1..127 (CiA 301); the arm uses 1..4 by default.

Pure module: stdlib only.
"""

from __future__ import annotations

from enum import Enum
from typing import NamedTuple

from berthil.errors import ProtocolError

NODE_ID_MIN: int = 1
NODE_ID_MAX: int = 127
DEFAULT_NODE_IDS: tuple[int, ...] = (1, 2, 3, 4)
"""Node ids of the four joint drives (shoulder flexion, abduction, humeral rotation, elbow)."""

COB_ID_NMT: int = 0x000
COB_ID_SYNC: int = 0x080
COB_ID_EMCY_BASE: int = 0x080
COB_ID_TPDO1_BASE: int = 0x180
COB_ID_RPDO1_BASE: int = 0x200
COB_ID_TPDO2_BASE: int = 0x280
COB_ID_SDO_RESPONSE_BASE: int = 0x580
COB_ID_SDO_REQUEST_BASE: int = 0x600
COB_ID_HEARTBEAT_BASE: int = 0x700
COB_ID_MAX: int = 0x7FF
"""Largest 11-bit identifier."""


class FrameKind(Enum):
    """What an incoming CAN identifier carries."""

    NMT = "nmt"
    SYNC = "sync"
    EMCY = "emcy"
    FEEDBACK_FAST = "tpdo1"
    COMMAND = "rpdo1"
    FEEDBACK_SLOW = "tpdo2"
    SDO_RESPONSE = "sdo_response"
    SDO_REQUEST = "sdo_request"
    HEARTBEAT = "heartbeat"
    UNKNOWN = "unknown"


class FrameClass(NamedTuple):
    """Result of :func:`classify`: the kind and, for per-node frames, the node id."""

    kind: FrameKind
    node_id: int | None


def check_node_id(node_id: int) -> int:
    """Return ``node_id`` if it is an int in 1..127, else raise :class:`ProtocolError`."""
    if type(node_id) is not int or not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ProtocolError(
            f"node id must be an int in {NODE_ID_MIN}..{NODE_ID_MAX}, got {node_id!r}"
        )
    return node_id


def cob_id_emcy(node_id: int) -> int:
    """COB-ID of the node's EMCY frame (0x080 + node)."""
    return COB_ID_EMCY_BASE + check_node_id(node_id)


def cob_id_feedback_fast(node_id: int) -> int:
    """COB-ID of the node's TPDO1 fast feedback (0x180 + node)."""
    return COB_ID_TPDO1_BASE + check_node_id(node_id)


def cob_id_command(node_id: int) -> int:
    """COB-ID of the node's RPDO1 current command (0x200 + node)."""
    return COB_ID_RPDO1_BASE + check_node_id(node_id)


def cob_id_feedback_slow(node_id: int) -> int:
    """COB-ID of the node's TPDO2 slow feedback (0x280 + node)."""
    return COB_ID_TPDO2_BASE + check_node_id(node_id)


def cob_id_sdo_response(node_id: int) -> int:
    """COB-ID of the node's SDO responses, drive -> master (0x580 + node)."""
    return COB_ID_SDO_RESPONSE_BASE + check_node_id(node_id)


def cob_id_sdo_request(node_id: int) -> int:
    """COB-ID of SDO requests to the node, master -> drive (0x600 + node)."""
    return COB_ID_SDO_REQUEST_BASE + check_node_id(node_id)


def cob_id_heartbeat(node_id: int) -> int:
    """COB-ID of the node's heartbeat (0x700 + node)."""
    return COB_ID_HEARTBEAT_BASE + check_node_id(node_id)


_UNKNOWN = FrameClass(FrameKind.UNKNOWN, None)


def _build_classes() -> tuple[FrameClass, ...]:
    classes = [_UNKNOWN] * (COB_ID_MAX + 1)
    classes[COB_ID_NMT] = FrameClass(FrameKind.NMT, None)
    classes[COB_ID_SYNC] = FrameClass(FrameKind.SYNC, None)
    for base, kind in (
        (COB_ID_EMCY_BASE, FrameKind.EMCY),
        (COB_ID_TPDO1_BASE, FrameKind.FEEDBACK_FAST),
        (COB_ID_RPDO1_BASE, FrameKind.COMMAND),
        (COB_ID_TPDO2_BASE, FrameKind.FEEDBACK_SLOW),
        (COB_ID_SDO_RESPONSE_BASE, FrameKind.SDO_RESPONSE),
        (COB_ID_SDO_REQUEST_BASE, FrameKind.SDO_REQUEST),
        (COB_ID_HEARTBEAT_BASE, FrameKind.HEARTBEAT),
    ):
        for node_id in range(NODE_ID_MIN, NODE_ID_MAX + 1):
            classes[base + node_id] = FrameClass(kind, node_id)
    return tuple(classes)


_CLASSES: tuple[FrameClass, ...] = _build_classes()


def classify(can_id: int) -> FrameClass:
    """Kind and node id of an incoming identifier; never raises.

    Identifiers outside the table above (other PDOs, TIME, LSS, 29-bit ids,
    negative numbers, node id 0 in a per-node range) give
    ``FrameClass(FrameKind.UNKNOWN, None)``.
    """
    if type(can_id) is int and 0 <= can_id <= COB_ID_MAX:
        return _CLASSES[can_id]
    return _UNKNOWN
