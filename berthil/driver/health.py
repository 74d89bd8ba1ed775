"""Per-drive and per-bus health counters of the drive client.

The receive path never raises: a frame that fails a check is counted here under
its :class:`RejectReason` and dropped before it reaches the client's state.
Ages are differences of the injected clock [s].

Pure module: stdlib and :mod:`berthil.protocol` only. :class:`RejectReason` is the
protocol's own (one enum for both ends of the bus), re-exported here. The client's
receive path mutates :class:`DriveHealth` and :class:`BusHealth` in its thread;
:meth:`HealthMonitor.snapshot` gives an immutable copy for telemetry and tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

from berthil.protocol.codec import RejectReason


@dataclass(slots=True)
class DriveHealth:
    """Mutable counters of one drive (owned by the client's receive path)."""

    node_id: int
    rejected: dict[RejectReason, int] = field(
        default_factory=lambda: dict.fromkeys(RejectReason, 0)
    )
    accepted_fast: int = 0
    """Valid TPDO1 frames taken into the state."""
    accepted_slow: int = 0
    """Valid TPDO2 frames taken into the state."""
    accepted_after_loss: int = 0
    """Valid TPDO1 whose counter skipped exactly the frames known to be lost."""
    resyncs: int = 0
    """Valid TPDO1 accepted by an alive-counter re-sync (two consecutive counters after a
    rejected one: the drive's sequence moved on, e.g. after a reboot)."""
    missed_cycles: int = 0
    """Cycles that ended without a valid TPDO1 from this drive (value held)."""
    missed_streak: int = 0
    """Consecutive cycles without a valid TPDO1, up to the last collect."""
    missed_slow: int = 0
    """Due TPDO2 frames that did not arrive in their cycle."""
    missed_slow_streak: int = 0
    """Consecutive due TPDO2 frames that did not arrive."""
    heartbeats: int = 0
    emergencies: int = 0
    last_emcy_code: int | None = None
    last_valid_rx_s: float = math.nan
    """Clock time of the last accepted frame of any kind [s]."""
    last_heartbeat_s: float = math.nan
    """Clock time of the last valid heartbeat [s]."""
    heartbeat_state: int | None = None
    """NMT state in the last valid heartbeat."""

    def reject(self, reason: RejectReason) -> None:
        self.rejected[reason] += 1

    def snapshot(self, now_s: float) -> DriveHealthSnapshot:
        return DriveHealthSnapshot(
            node_id=self.node_id,
            rejected=MappingProxyType({r.value: n for r, n in self.rejected.items()}),
            accepted_fast=self.accepted_fast,
            accepted_slow=self.accepted_slow,
            accepted_after_loss=self.accepted_after_loss,
            resyncs=self.resyncs,
            missed_cycles=self.missed_cycles,
            missed_streak=self.missed_streak,
            missed_slow=self.missed_slow,
            missed_slow_streak=self.missed_slow_streak,
            heartbeats=self.heartbeats,
            emergencies=self.emergencies,
            last_emcy_code=self.last_emcy_code,
            last_valid_frame_age_s=now_s - self.last_valid_rx_s,
            heartbeat_age_s=now_s - self.last_heartbeat_s,
            heartbeat_state=self.heartbeat_state,
        )


@dataclass(frozen=True, slots=True)
class DriveHealthSnapshot:
    """One drive's health at one clock time (ages are NaN before the first frame)."""

    node_id: int
    rejected: MappingProxyType[str, int]
    """Rejected frames per :class:`RejectReason` value."""
    accepted_fast: int
    accepted_slow: int
    accepted_after_loss: int
    resyncs: int
    missed_cycles: int
    missed_streak: int
    missed_slow: int
    missed_slow_streak: int
    heartbeats: int
    emergencies: int
    last_emcy_code: int | None
    last_valid_frame_age_s: float
    """Age of the last accepted frame [s]."""
    heartbeat_age_s: float
    """Age of the last heartbeat [s]."""
    heartbeat_state: int | None

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass(slots=True)
class BusHealth:
    """Mutable bus-wide counters."""

    cycles: int = 0
    """Completed collects."""
    degraded_cycles: int = 0
    """Cycles in which at least one drive's feedback was held."""
    unknown_id: int = 0
    """Frames with an identifier no drive of ours sends (see RejectReason.UNKNOWN_ID)."""
    error_frames: int = 0
    """CAN error frames reported by the interface."""
    bus_errors: int = 0
    """python-can errors while sending or receiving."""
    clamped_commands: int = 0
    """Command entries clamped to the current limit."""
    refused_commands: int = 0
    """send_commands calls refused (not a finite real array of shape (n,)); 0 mA sent instead."""
    late_frames: int = 0
    """Valid TPDO1 / TPDO2 read outside a collect (after their cycle's collect gave up, or
    sent between cycles): counted, never taken into the state."""


@dataclass(frozen=True, slots=True)
class HealthSnapshot:
    """The whole client's health at one clock time."""

    t_s: float
    drives: tuple[DriveHealthSnapshot, ...]
    cycles: int
    degraded_cycles: int
    unknown_id: int
    error_frames: int
    bus_errors: int
    clamped_commands: int
    refused_commands: int
    late_frames: int

    def rejected(self, reason: RejectReason) -> int:
        """Frames rejected for ``reason`` on all drives (plus unknown ids for UNKNOWN_ID)."""
        total = sum(d.rejected[reason.value] for d in self.drives)
        return total + (self.unknown_id if reason is RejectReason.UNKNOWN_ID else 0)


class HealthMonitor:
    """All counters of one client: one :class:`DriveHealth` per node, one :class:`BusHealth`."""

    def __init__(self, node_ids: Sequence[int]) -> None:
        self.drives: tuple[DriveHealth, ...] = tuple(DriveHealth(n) for n in node_ids)
        self.bus = BusHealth()

    def snapshot(self, now_s: float) -> HealthSnapshot:
        b = self.bus
        return HealthSnapshot(
            t_s=now_s,
            drives=tuple(d.snapshot(now_s) for d in self.drives),
            cycles=b.cycles,
            degraded_cycles=b.degraded_cycles,
            unknown_id=b.unknown_id,
            error_frames=b.error_frames,
            bus_errors=b.bus_errors,
            clamped_commands=b.clamped_commands,
            refused_commands=b.refused_commands,
            late_frames=b.late_frames,
        )
