"""python-can's ``virtual`` bus with a cheaper frame copy and an exact non-blocking receive.

:class:`can.interfaces.virtual.VirtualBus` deep-copies every frame once per
receiver (``copy.deepcopy`` of a :class:`can.Message`, ~10 µs a frame here),
which is most of what an in-process cycle of 13 frames costs. This subclass
builds each copy directly and is otherwise the same bus: the same channels
(``can.interfaces.virtual.channels``), so it talks to every other
``can.Bus(interface="virtual")`` in the process, the same timestamps, filters,
queues and shutdown. :func:`berthil.bus.open_bus` uses it whenever the interface
is ``virtual``.

Receiving: python-can's ``BusABC.recv`` filters in software and, with
``timeout=0``, returns ``None`` at the first frame a filter drops even when
matching frames are queued behind it. Single-threaded lock-step needs "``None``
means nothing matching is queued", so :meth:`FastVirtualBus.recv` drains past
dropped frames; its filter test is a set lookup for exact 11-bit filters (the
only kind berthil installs) instead of a loop over the filter list.
"""

from __future__ import annotations

import queue
import time
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

_STD_MASK = 0x7FF
_EXT_MASK = 0x1FFFFFFF


class FastVirtualBus(VirtualBus):
    """A :class:`~can.interfaces.virtual.VirtualBus` with a cheap ``send`` and exact ``recv``."""

    _match_all: bool = True
    _exact_std: frozenset[int] = frozenset()
    _exact_ext: frozenset[int] = frozenset()
    _masked: tuple[tuple[int, int, bool | None], ...] = ()

    def _apply_filters(self, filters: Any) -> None:
        """Precompute the filters (called by ``set_filters``): exact ids into sets."""
        exact_std: set[int] = set()
        exact_ext: set[int] = set()
        masked: list[tuple[int, int, bool | None]] = []
        for f in filters or ():
            can_id, mask, extended = int(f["can_id"]), int(f["can_mask"]), f.get("extended")
            if extended is False and mask & _STD_MASK == _STD_MASK:
                exact_std.add(can_id & _STD_MASK)
            elif extended is True and mask & _EXT_MASK == _EXT_MASK:
                exact_ext.add(can_id & _EXT_MASK)
            else:
                masked.append((can_id, mask, extended))
        self._match_all = not filters
        self._exact_std = frozenset(exact_std)
        self._exact_ext = frozenset(exact_ext)
        self._masked = tuple(masked)

    def _accepts(self, msg: can.Message) -> bool:
        """The installed filters pass ``msg`` (same rule as ``BusABC._matches_filters``)."""
        can_id = msg.arbitration_id
        if msg.is_extended_id:
            if can_id in self._exact_ext:
                return True
        elif can_id in self._exact_std:
            return True
        for f_id, f_mask, f_ext in self._masked:
            if (f_ext is None or f_ext == msg.is_extended_id) and (f_id ^ can_id) & f_mask == 0:
                return True
        return False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame the filters pass; ``None`` once ``timeout`` [s] has passed.

        ``timeout=0``: ``None`` exactly when no passing frame is queued.
        """
        self._check_if_open()
        q = self.queue
        if self._match_all:
            try:
                if timeout is None:
                    return q.get()
                if timeout <= 0.0:
                    return q.get_nowait()
                return q.get(timeout=timeout)
            except queue.Empty:
                return None
        accepts = self._accepts
        while True:  # what is queued already
            try:
                msg = q.get_nowait()
            except queue.Empty:
                break
            if accepts(msg):
                return msg
        if timeout is not None and timeout <= 0.0:
            return None
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            try:
                if deadline is None:
                    msg = q.get()
                else:
                    left = deadline - time.perf_counter()
                    if left <= 0.0:
                        return None
                    msg = q.get(timeout=left)
            except queue.Empty:
                return None
            if accepts(msg):
                return msg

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


__all__ = ["FastVirtualBus"]
