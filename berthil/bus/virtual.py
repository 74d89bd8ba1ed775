"""python-can's ``virtual`` bus with a cheaper frame copy and an exact non-blocking receive.

:class:`can.interfaces.virtual.VirtualBus` deep-copies every frame once per
receiver (``copy.deepcopy`` of a :class:`can.Message`, ~10 µs a frame here),
which is most of what an in-process cycle of 13 frames costs. This subclass
builds each copy directly and is otherwise the same bus: the same channels
(``can.interfaces.virtual.channels``), so it talks to every other
``can.Bus(interface="virtual")`` in the process, the same timestamps, filters,
queues and shutdown. :func:`berthil.bus.open_bus` uses it whenever the interface
is ``virtual``.

Queues: python-can's virtual bus gives each receiver a :class:`queue.Queue`, whose
``put`` and ``get`` each take a lock and notify a condition (~3 µs a frame here).
This bus's receive queue is a :class:`FrameQueue`: a deque that takes a lock only
when its reader actually blocks, with the ``put`` / ``get`` API python-can's own
virtual buses call on it (they send into it like into any other queue). The queue
is unbounded (python-can's default, ``rx_queue_size=0``).

The raw-frame lane: a classic data frame with an 11-bit id sent by :meth:`FastVirtualBus.
send_frame` goes to the other ``FastVirtualBus`` ends as a light tuple ``(timestamp,
arbitration_id, data, 0)`` (one tuple shared by every such receiver, ``data`` immutable
``bytes``), not as a :class:`can.Message` per receiver. A receiver that reads with
:meth:`FastVirtualBus.recv_frames` / :meth:`FastVirtualBus.recv_frame` (the master and the
emulator, through :func:`berthil.bus.frame_drain` / :func:`berthil.bus.frame_reader`)
takes the tuple as it is; one that reads with python-can's
``recv()`` (a ``can.Logger``, a ``Notifier``, a script) gets a :class:`can.Message` built
for it then, the same message python-can's virtual bus would have delivered (received,
stamped at send, on this channel). Every other receiver on the channel (python-can's own
``VirtualBus``) gets its own message copy at send, as before.

A burst (:meth:`FastVirtualBus.send_frames`: several frames, in order, one time stamp, one
route to the receivers) is what a lock-step cycle sends at once: the master's RPDO1s, the
drives' answer to a SYNC.

Receiving: python-can's ``BusABC.recv`` filters in software and, with
``timeout=0``, returns ``None`` at the first frame a filter drops even when
matching frames are queued behind it. Single-threaded lock-step needs "``None``
means nothing matching is queued", so :meth:`FastVirtualBus.recv` drains past
dropped frames; its filter test is a set lookup for exact 11-bit filters (the
only kind berthil installs) instead of a loop over the filter list.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import can
import can.interfaces.virtual
from can.interfaces.virtual import VirtualBus

_STD_MASK = 0x7FF
_EXT_MASK = 0x1FFFFFFF

Frame = tuple[float, int, bytes, int]
"""A received frame, light: (timestamp [s since the epoch, python-can's stamp],
arbitration id, data bytes, flags :data:`FLAG_EXTENDED` | :data:`FLAG_REMOTE` |
:data:`FLAG_ERROR` | :data:`FLAG_FD` (0: a classic data frame with an 11-bit id))."""
FLAG_EXTENDED = 1
FLAG_REMOTE = 2
FLAG_ERROR = 4
FLAG_FD = 8


class FramesNotSent(can.CanOperationError):
    """A burst of frames (:meth:`FastVirtualBus.send_frames`, :func:`berthil.bus.
    frame_burst_sender`) stopped at frame ``index``: the frames before it went out, that
    one and the rest did not. ``cause`` is the error of that frame's send."""

    def __init__(self, index: int, cause: can.CanError) -> None:
        super().__init__(f"frame {index} of the burst not sent: {cause}")
        self.index = index
        self.cause = cause


def frame_of(msg: can.Message) -> Frame:
    """The light form of a python-can message (``data`` copied into ``bytes``)."""
    flags = (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
        | (FLAG_FD if msg.is_fd else 0)
    )
    return (msg.timestamp, msg.arbitration_id, bytes(msg.data), flags)


class FrameQueue:
    """An unbounded FIFO with the :class:`queue.Queue` calls a virtual bus makes.

    ``put`` appends (thread-safe under the GIL) and takes the lock only to wake a
    reader blocked in ``get``; ``get`` pops without a lock when something is queued.
    A reader registers as waiting under the lock and looks again before it sleeps, so
    a frame put meanwhile is never missed.
    """

    __slots__ = ("_cond", "_items", "_waiting")

    def __init__(self) -> None:
        self._items: deque[can.Message | Frame] = deque()
        self._cond = threading.Condition(threading.Lock())
        self._waiting = 0

    def put(
        self, item: can.Message | Frame, block: bool = True, timeout: float | None = None
    ) -> None:
        self._items.append(item)
        if self._waiting:
            self.wake()

    def wake(self) -> None:
        """Wake the reader blocked in :meth:`get` (after an append)."""
        with self._cond:
            self._cond.notify()

    def put_nowait(self, item: can.Message | Frame) -> None:
        self.put(item)

    def get_nowait(self) -> can.Message | Frame:
        try:
            return self._items.popleft()
        except IndexError:
            raise queue.Empty from None

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message | Frame:
        items = self._items
        try:
            return items.popleft()
        except IndexError:
            if not block:
                raise queue.Empty from None
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._cond:
            self._waiting += 1
            try:
                while True:
                    try:
                        return items.popleft()
                    except IndexError:
                        pass
                    if deadline is None:
                        self._cond.wait()
                    else:
                        left = deadline - time.perf_counter()
                        if left <= 0.0:
                            raise queue.Empty
                        self._cond.wait(left)
            finally:
                self._waiting -= 1

    def empty(self) -> bool:
        return not self._items

    def qsize(self) -> int:
        return len(self._items)


_Peers = tuple[tuple[deque["can.Message | Frame"], FrameQueue], ...]
"""The receivers a send appends to: each one's deque and its queue."""


class FastVirtualBus(VirtualBus):
    """A :class:`~can.interfaces.virtual.VirtualBus` with a cheap ``send``, a lock-light
    receive queue and an exact ``recv``."""

    def __init__(self, channel: Any = "channel-0", **kwargs: Any) -> None:
        if kwargs.get("rx_queue_size"):
            raise ValueError("FastVirtualBus has an unbounded receive queue (rx_queue_size=0)")
        # The filters as _apply_filters keeps them (python-can's __init__ sets them; set here
        # first, as instance attributes: a compiled class has no class-level defaults).
        self._match_all: bool = True
        self._exact_std: frozenset[int] = frozenset()
        self._exact_ext: frozenset[int] = frozenset()
        self._masked: tuple[tuple[int, int, bool | None], ...] = ()
        super().__init__(channel=channel, **kwargs)
        fast = FrameQueue()
        with can.interfaces.virtual.channels_lock:
            self.channel[self.channel.index(self.queue)] = fast  # type: ignore[call-overload]
            self.queue = fast  # type: ignore[assignment]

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
        return self._accepts_id(msg.arbitration_id, msg.is_extended_id)

    def _accepts_id(self, can_id: int, extended: bool) -> bool:
        """The installed filters pass a frame with ``can_id`` (29-bit if ``extended``)."""
        if extended:
            if can_id in self._exact_ext:
                return True
        elif can_id in self._exact_std:
            return True
        for f_id, f_mask, f_ext in self._masked:
            if (f_ext is None or f_ext == extended) and (f_id ^ can_id) & f_mask == 0:
                return True
        return False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame the filters pass; ``None`` once ``timeout`` [s] has passed.

        ``timeout=0``: ``None`` exactly when no passing frame is queued.
        """
        item = self._next(timeout)
        if type(item) is tuple:
            return self._message(item, is_rx=True)
        return item  # type: ignore[return-value]

    def recv_frame(self, timeout: float | None = None) -> Frame | None:
        """:meth:`recv` in the light form (see :data:`Frame`): no message is built for a
        frame of the raw lane."""
        items: deque[can.Message | Frame] = self.queue._items  # type: ignore[attr-defined]
        if items and self._open:  # the common case first: a raw-lane frame the filters pass
            first = items[0]
            if type(first) is tuple and (self._match_all or first[1] in self._exact_std):
                return items.popleft()  # type: ignore[return-value]
        got = self._next(timeout)
        if got is None or type(got) is tuple:
            return got
        return frame_of(got)  # type: ignore[arg-type]

    def recv_frames(self) -> list[Frame]:
        """Every frame queued now that the filters pass, in the light form, without
        waiting (empty: nothing is queued)."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        items: deque[can.Message | Frame] = self.queue._items  # type: ignore[attr-defined]
        out: list[Frame] = []
        if not items:
            return out
        match_all = self._match_all
        exact = self._exact_std
        popleft = items.popleft
        while items:
            item = popleft()
            if type(item) is tuple:  # the raw lane, as it is
                if match_all or item[1] in exact or self._accepts_id(item[1], False):
                    out.append(item)
            elif match_all or self._accepts(item):  # type: ignore[arg-type]
                out.append(frame_of(item))  # type: ignore[arg-type]
        return out

    def _next(self, timeout: float | None) -> can.Message | Frame | None:
        """The next queued item the filters pass (raw-lane tuple or message)."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        q = self.queue
        match_all = self._match_all
        exact = self._exact_std
        if type(q) is FrameQueue:  # what is queued already, without a lock (one reader)
            items = q._items
            while items:
                item = items.popleft()
                if type(item) is tuple:  # raw lane: a classic frame, 11-bit id
                    if match_all or item[1] in exact or self._accepts_id(item[1], False):
                        return item
                elif (
                    match_all
                    or (item.arbitration_id in exact and not item.is_extended_id)
                    or self._accepts(item)
                ):
                    return item
        if timeout is not None and timeout <= 0.0:
            if type(q) is FrameQueue:
                return None
            deadline: float | None = time.perf_counter()
        else:
            deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            try:
                if deadline is None:
                    got = q.get()
                else:
                    left = deadline - time.perf_counter()
                    got = q.get(timeout=left) if left > 0.0 else q.get_nowait()
            except queue.Empty:
                return None
            if type(got) is tuple:
                if match_all or self._accepts_id(got[1], False):
                    return got
            elif match_all or self._accepts(got):
                return got

    def send_frame(self, cob_id: int, data: bytes | bytearray | memoryview) -> None:
        """Send a classic data frame with an 11-bit ``cob_id`` without a message to copy.

        The same as ``send(can.Message(arbitration_id=cob_id, data=data,
        is_extended_id=False))``: every ``FastVirtualBus`` end gets the raw-lane tuple,
        every other receiver its own stamped message.
        """
        if not self._open:
            self._check_if_open()  # raises python-can's error
        timestamp = time.time()  # noqa: TID251  (python-can's virtual bus stamps wall time)
        if type(data) is not bytes:
            data = bytes(data)
        frame = (timestamp, cob_id, data, 0)
        routed, peers, single = self._routes
        if self.channel != routed:  # receivers joined or left the channel since the last send
            routed, peers, single = self._routes = self._route(self.channel)
        if single is not None:  # one other end (a lock-step pair): append to its deque
            single._items.append(frame)
            if single._waiting:
                single.wake()
            return
        self._fan_out((frame,), peers)

    def send_frames(
        self, cob_ids: Sequence[int], datas: Sequence[bytes | bytearray | memoryview]
    ) -> None:
        """Send classic data frames with 11-bit ids as one burst: ``cob_ids[k]`` with
        ``datas[k]``, in order, one time stamp for all.

        The same as :meth:`send_frame` of each pair in turn (every receiver gets them in
        this order), with one route to the receivers for the burst: a lock-step pair's
        cycle (a master's RPDO1s, the drives' answer to a SYNC) in one call.

        Raises:
            FramesNotSent: the bus is closed (``index`` 0: nothing went out; the cause is
                python-can's error).
        """
        if not self._open:
            try:
                self._check_if_open()
            except can.CanError as exc:
                raise FramesNotSent(0, exc) from exc
        timestamp = time.time()  # noqa: TID251  (python-can's virtual bus stamps wall time)
        frames: list[Frame] = []
        append = frames.append
        for cob_id, data in zip(cob_ids, datas):  # noqa: B905  (no keyword: checked below)
            append((timestamp, cob_id, data if type(data) is bytes else bytes(data), 0))
        if len(frames) != len(cob_ids) or len(datas) != len(cob_ids):
            raise ValueError(f"{len(cob_ids)} COB-IDs for {len(datas)} frames")
        routed, peers, single = self._routes
        if self.channel != routed:  # receivers joined or left the channel since the last send
            routed, peers, single = self._routes = self._route(self.channel)
        if single is not None:
            single._items.extend(frames)
            if single._waiting:
                single.wake()
            return
        self._fan_out(frames, peers)

    def _fan_out(self, frames: Sequence[Frame], peers: _Peers | None) -> None:
        """Hand raw-lane ``frames`` (stamped, in order) to every receiver but a single peer:
        appended to each peer's deque (``peers``, see :meth:`_route`), else each receiver of
        the channel its own way (a message for python-can's queues and for this bus when it
        receives its own frames)."""
        if peers is not None:  # the common case (see _route): append to each deque
            for items, peer in peers:
                items.extend(frames)
                if peer._waiting:
                    peer.wake()
            return
        own = self.queue
        for bus_queue in self.channel:
            if bus_queue is own:
                if not self.receive_own_messages:
                    continue
                for frame in frames:
                    bus_queue.put(self._message(frame, is_rx=False))
            elif type(bus_queue) is FrameQueue:
                bus_queue._items.extend(frames)
                if bus_queue._waiting:
                    bus_queue.wake()
            else:
                for frame in frames:
                    bus_queue.put(self._message(frame, is_rx=True))

    _routes: tuple[list[Any] | None, _Peers | None, FrameQueue | None] = (None, None, None)
    """What :meth:`_route` made of the channel's receive queues at the last send that saw
    them change: a copy of the queue list, the peers (or None) and the only peer (or
    None). One attribute, so a send in another thread reads all of one route."""

    def _route(self, channel: list[Any]) -> tuple[list[Any], _Peers | None, FrameQueue | None]:
        """The receivers of ``channel`` as a send reaches them when every one but this bus
        is a :class:`FrameQueue` and this bus does not receive its own frames: each one's
        deque and queue, in channel order (a send appends to each), and that queue if it is
        the only one; None otherwise."""
        own = self.queue
        peers = [q for q in channel if q is not own]
        if self.receive_own_messages or any(type(q) is not FrameQueue for q in peers):
            return list(channel), None, None
        single = peers[0] if len(peers) == 1 else None
        return list(channel), tuple((q._items, q) for q in peers), single

    def _message(self, frame: Frame, *, is_rx: bool) -> can.Message:
        """A message of the raw-lane ``frame`` sent here (for a receiver that wants one)."""
        timestamp, cob_id, data, _ = frame
        # positional (cheaper than keywords): timestamp, arbitration_id, is_extended_id,
        # is_remote_frame, is_error_frame, channel, dlc, data, is_fd, is_rx
        return can.Message(
            timestamp,
            cob_id,
            False,
            False,
            False,
            self.channel_id,
            len(data),
            bytearray(data),
            False,
            is_rx,
        )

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


__all__ = [
    "FLAG_ERROR",
    "FLAG_EXTENDED",
    "FLAG_FD",
    "FLAG_REMOTE",
    "FastVirtualBus",
    "Frame",
    "FrameQueue",
    "FramesNotSent",
    "frame_of",
]
