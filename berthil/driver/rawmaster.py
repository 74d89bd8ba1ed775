"""A bare master for scripts, tests and benchmarks: raw frames in, raw frames out.

:class:`RawMaster` is no drive client (:class:`~berthil.driver.DriveClient` is): it sends
exactly what it is told (NMT, SYNC, RPDO1 with correct or deliberately wrong E2E
fields, any raw frame) and hands back every frame it received, in order, with the
receive time. It is what ``tools/bench_emulator.py`` uses as the "bare sender" and
what the emulator's tests use to look at the wire.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import can

from berthil.bus.virtual import FastVirtualBus
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    CONTROL_SHUTDOWN,
    CONTROL_SWITCH_ON,
    CycleCodec,
    NmtCommand,
    encode_nmt,
)
from berthil.protocol.ids import COB_ID_NMT, COB_ID_SYNC, FrameKind, classify


class WireFrame(NamedTuple):
    """One frame seen on the bus."""

    cob_id: int
    data: bytes
    timestamp: float
    """python-can's receive time stamp [s] (wall clock of the bus backend)."""

    @property
    def kind(self) -> FrameKind:
        return classify(self.cob_id).kind

    @property
    def node_id(self) -> int:
        """The node the frame belongs to; 0 for NMT, SYNC and unknown identifiers."""
        return classify(self.cob_id).node_id or 0


class RawMaster:
    """Raw access to the drives' bus.

    Args:
        bus: an open python-can bus (not shut down by :meth:`close`), or
        channel: a ``virtual`` channel to open (shut down by :meth:`close`).
        node_ids: drives addressed by :meth:`command` (joint order).
    """

    def __init__(
        self,
        bus: can.BusABC | None = None,
        *,
        channel: str | None = None,
        node_ids: Sequence[int] = (1, 2, 3, 4),
    ) -> None:
        if (bus is None) == (channel is None):
            raise ValueError("give exactly one of bus and channel")
        self._owns_bus = bus is None
        if bus is None:
            bus = FastVirtualBus(channel=str(channel))
        self.bus: can.BusABC = bus
        self.node_ids = tuple(node_ids)
        self.codec = CycleCodec(self.node_ids)
        """Encodes commands with per-node alive counters (``codec.reset_alive()``)."""
        self._index = {n: i for i, n in enumerate(self.node_ids)}

    def send(self, cob_id: int, data: bytes = b"") -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def nmt(self, command: NmtCommand | int, node_id: int = 0) -> None:
        """NMT command to one node (0: all)."""
        self.send(COB_ID_NMT, encode_nmt(command, node_id))

    def sync(self) -> None:
        self.send(COB_ID_SYNC)

    def command(self, node_id: int, current_ma: int, control: int) -> bytes:
        """A valid RPDO1 (next alive counter); returns the data sent."""
        i = self._index[node_id]
        data = self.codec.encode_command(i, current_ma, control)
        self.send(self.codec.cob_ids_command[i], data)
        return data

    def command_all(self, current_ma: Sequence[int], control: int) -> None:
        """One valid RPDO1 per drive, joint order."""
        codec = self.codec
        for i, c in enumerate(current_ma):
            self.send(codec.cob_ids_command[i], codec.encode_command(i, int(c), control))

    def enable_all(self, current_ma: Sequence[int] | None = None) -> None:
        """The enable sequence to every drive, one command each: shutdown, switch on, enable
        operation (``current_ma`` [mA] with the last; default 0). The drives take them in
        order on reception, so one pump (or one SYNC period) later they are enabled."""
        zeros = [0] * len(self.codec.node_ids)
        self.command_all(zeros, CONTROL_SHUTDOWN)
        self.command_all(zeros, CONTROL_SWITCH_ON)
        self.command_all(zeros if current_ma is None else current_ma, CONTROL_ENABLE_OPERATION)

    def frames(self) -> list[WireFrame]:
        """Every frame already received, oldest first (does not wait)."""
        out: list[WireFrame] = []
        recv = self.bus.recv
        while (msg := recv(0.0)) is not None:
            out.append(WireFrame(msg.arbitration_id, bytes(msg.data), msg.timestamp))
        return out

    def wait_for(
        self, predicate: Callable[[list[WireFrame]], bool], timeout_s: float = 2.0
    ) -> list[WireFrame]:
        """Collect frames (real time) until ``predicate(frames so far)`` holds.

        Raises:
            TimeoutError: not within ``timeout_s``, with the frames seen.
        """
        seen: list[WireFrame] = []
        deadline = time.monotonic() + timeout_s  # a wait for I/O: a real-time bound
        while not predicate(seen):
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise TimeoutError(
                    f"condition not met within {timeout_s} s; saw {len(seen)} frames:"
                    f" {[hex(f.cob_id) for f in seen[-20:]]}"
                )
            msg = self.bus.recv(min(left, 0.05))
            if msg is not None:
                seen.append(WireFrame(msg.arbitration_id, bytes(msg.data), msg.timestamp))
        return seen

    def close(self) -> None:
        if self._owns_bus:
            self.bus.shutdown()

    def __enter__(self) -> RawMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["RawMaster", "WireFrame"]
