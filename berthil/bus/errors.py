"""The bus layer's error: python-can could not open, send on or receive from the bus."""

from __future__ import annotations

from berthil.errors import BerthilError


class BusError(BerthilError):
    """python-can could not open, send on or receive from the CAN bus.

    Attributes:
        interface: the python-can interface (``socketcan``, ``virtual``, ...), or ``None``.
        channel: the channel (``can0``, ``vcan0``, ...), or ``None``.
        operation: what was attempted: ``"open"``, ``"send"`` or ``"receive"``.
        frame_id: the CAN identifier being sent, or ``None``.
        reason: the underlying error's text.
    """

    def __init__(
        self,
        interface: str | None,
        channel: object,
        operation: str,
        reason: str,
        *,
        frame_id: int | None = None,
    ) -> None:
        self.interface = interface
        self.channel = None if channel is None else str(channel)
        self.operation = operation
        self.frame_id = frame_id
        self.reason = reason
        frame = f" frame 0x{frame_id:03X}" if frame_id is not None else ""
        super().__init__(
            f"CAN bus interface={interface!r} channel={self.channel!r}: {operation}{frame}"
            f" failed: {reason}"
        )


__all__ = ["BusError"]
