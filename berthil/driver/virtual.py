"""python-can's ``virtual`` bus with a cheaper copy of each frame for each receiver.

:class:`can.interfaces.virtual.VirtualBus` deep-copies every frame once per
receiver (``copy.deepcopy`` of a :class:`can.Message`, ~10 µs a frame here),
which is most of what an in-process cycle of 13 frames costs. This subclass
builds each copy directly and is otherwise the same bus: the same channels
(``can.interfaces.virtual.channels``), so it talks to every other
``can.Bus(interface="virtual")`` in the process, the same timestamps, filters,
queues and shutdown. :func:`berthil.driver.bus.open_bus` uses it whenever the
interface is ``virtual``.
"""

from __future__ import annotations

import queue
import time

import can
from can.interfaces.virtual import VirtualBus


class FastVirtualBus(VirtualBus):
    """A :class:`~can.interfaces.virtual.VirtualBus` whose ``send`` copies frames cheaply."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        # python-can's virtual bus stamps frames with wall-clock time; keep that.
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()  # noqa: TID251
        all_sent = True
        own = self.queue
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            copy = can.Message(
                timestamp=timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=bytearray(msg.data),
                is_fd=msg.is_fd,
                is_rx=bus_queue is not own,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
            )
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
