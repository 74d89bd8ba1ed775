"""python-can receive filters of the two ends of the drives' bus, named by direction.

One exact 11-bit filter per identifier the other end sends. python-can applies
them in the kernel or the adapter where the backend can (SocketCAN:
``CAN_RAW_FILTER``) and in software otherwise. A filter matches the identifier
only, not the RTR bit: remote frames with a matching id still pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_NMT,
    COB_ID_RPDO1_BASE,
    COB_ID_SDO_REQUEST_BASE,
    COB_ID_SDO_RESPONSE_BASE,
    COB_ID_SYNC,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
)

if TYPE_CHECKING:
    from can.typechecking import CanFilter

DRIVE_TO_MASTER_BASES: tuple[int, ...] = (
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_SDO_RESPONSE_BASE,
)
"""Function-code bases of the frames a drive sends to the master."""
MASTER_TO_DRIVE_BASES: tuple[int, ...] = (COB_ID_RPDO1_BASE, COB_ID_SDO_REQUEST_BASE)
"""Function-code bases of the per-node frames the master sends to a drive."""

_EXACT_11_BIT_MASK = 0x7FF
_HEARTBEAT_RANGE_MASK = 0x780


def _exact(cob_ids: Sequence[int]) -> list[CanFilter]:
    return [
        {"can_id": cob_id, "can_mask": _EXACT_11_BIT_MASK, "extended": False} for cob_id in cob_ids
    ]


def drive_to_master_ids(node_ids: Sequence[int]) -> list[int]:
    """The identifiers the drives ``node_ids`` send, by function code then node id."""
    return [base + n for base in DRIVE_TO_MASTER_BASES for n in node_ids]


def drive_to_master_filters(node_ids: Sequence[int]) -> list[CanFilter]:
    """What the master listens to: TPDO1, TPDO2, EMCY, heartbeat and SDO response of
    ``node_ids`` (5 exact filters per node, in order of function code then node id)."""
    return _exact(drive_to_master_ids(node_ids))


def master_to_drive_filters(node_ids: Sequence[int]) -> list[CanFilter]:
    """What the drives listen to: NMT, SYNC, their RPDO1 and SDO requests (exact), and
    every node's heartbeat (one mask filter, for the drives' heartbeat consumer 0x1016)."""
    exact = _exact(
        [COB_ID_NMT, COB_ID_SYNC, *(b + n for b in MASTER_TO_DRIVE_BASES for n in node_ids)]
    )
    exact.append(
        {"can_id": COB_ID_HEARTBEAT_BASE, "can_mask": _HEARTBEAT_RANGE_MASK, "extended": False}
    )
    return exact


__all__ = [
    "DRIVE_TO_MASTER_BASES",
    "MASTER_TO_DRIVE_BASES",
    "drive_to_master_filters",
    "drive_to_master_ids",
    "master_to_drive_filters",
]
