"""A CAN bus across processes on one machine: python-can interface ``berthil-tcp``.

python-can's ``virtual`` bus lives inside one process. This bus joins processes:
every ``berthil-tcp`` bus connects over TCP to one hub (:class:`~berthil.bus.tcp_hub.TcpHub`,
hosted by ``berthil emulate`` on this interface or by ``berthil bus serve``), and the
hub forwards each frame to every other bus on it, in the order it read them. It
behaves as a CAN bus for every python-can consumer::

    can.Bus(interface="berthil-tcp", channel="127.0.0.1:47230")
    canopen.Network().connect(interface="berthil-tcp", channel="127.0.0.1:47230")
    python -m can.viewer -i berthil-tcp -c 127.0.0.1:47230

What it guarantees and what it does not:

* No frame is lost or reordered while the connection stands (TCP). A peer that
  cannot keep up is not silently skipped: the hub disconnects it (a few MiB
  behind) with a reason, which that peer's next ``recv`` raises.
* A frame from one peer reaches all the others; it comes back to its sender only
  with ``receive_own_messages=True`` (marked ``is_rx=False``), in bus order.
* The hub going away (its process ended or shut it down) is a
  :class:`TcpBusClosedError` (a ``can.CanOperationError``) on the next ``send`` or
  ``recv`` of every peer, naming the hub address; a hub that is not there at open
  is a :class:`TcpHubUnreachableError` (a ``can.CanInitializationError``) that says
  how to start one. A peer that leaves is, as on a real bus, just silence to the
  others (the drive client's heartbeat and feedback checks see it).
* Receive time stamps are taken when the bytes are read (``time.time()`` base, as
  python-can's ``virtual`` bus), all frames of one read with one stamp.
* Software filters (python-can's ``can_filters``); no bit rate, no error frames
  of its own, no bus arbitration: it carries frames, not bits.
* In the process that hosts the hub, a bus on the hub's address attaches to it
  directly (no socket, no extra thread hop); elsewhere it is a TCP connection
  with ``TCP_NODELAY``. Loopback only by default: the channel names the hub's
  host; a hub on another host is the user's choice (the traffic is not
  authenticated or encrypted).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import sys
import threading
import time
import weakref
from collections import deque
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, Protocol

import can

from berthil.bus.tcp_wire import (
    FLAG_BRS,
    FLAG_CONTROL,
    FLAG_ECHO,
    FLAG_ERROR,
    FLAG_ESI,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    HELLO_REPLY_SIZE,
    STATUS_OK,
    VERSION,
    Address,
    WireError,
    decode_hello_reply,
    decode_records,
    encode_frame,
    encode_hello,
    parse_address,
)
from berthil.errors import BerthilError

if TYPE_CHECKING:
    from berthil.bus.tcp_hub import TcpHub

log = logging.getLogger(__name__)

INTERFACE = "berthil-tcp"
"""The python-can interface name (entry point ``can.interface``)."""
CONNECT_TIMEOUT_S = 2.0
"""Longest wait for the hub to accept and answer the hello at open [s]."""
SEND_TIMEOUT_S = 5.0
"""Longest wait for room in the socket when ``send`` is given no timeout [s]."""
READ_SIZE = 262_144
"""Bytes asked of the socket per read."""
START_HINT = (
    "start one: `berthil emulate -c config/hardware/tcp_loopback.yaml` (the emulated arm"
    " hosts it) or `berthil bus serve -c config/hardware/tcp_loopback.yaml` (a hub alone)"
)
_PYTHON_CAN_OPTIONS = frozenset(
    {"bitrate", "data_bitrate", "fd", "timing", "single_handle", "app_name", "serial"}
)
"""Options python-can's config and tools give every backend; a TCP bus has no use for them."""


class TcpBusError(BerthilError):
    """Root of the TCP bus's errors.

    Attributes:
        address: the hub's ``host:port``.
        reason: what went wrong.
    """

    def __init__(self, address: Address | str, reason: str, message: str | None = None) -> None:
        self.address = str(address)
        self.reason = reason
        super().__init__(message or f"{INTERFACE} bus {self.address}: {reason}")


class TcpHubUnreachableError(TcpBusError, can.CanInitializationError):
    """No hub answered at the address when the bus was opened (the message says how to
    start one)."""


class TcpBusClosedError(TcpBusError, can.CanOperationError):
    """The connection to the hub is gone: the hub shut down, its process ended, or it
    disconnected this peer (the reason says which, when the hub told)."""


class TcpHubError(TcpBusError):
    """The hub cannot serve (address in use, not a local address, ...)."""


def peer_name() -> str:
    """How this process introduces itself to the hub (shown in the hub's log)."""
    argv = sys.argv if sys.argv and sys.argv[0] else ["python"]
    prog = os.path.basename(argv[0])
    if prog == "__main__.py":  # python -m PACKAGE
        prog = os.path.basename(os.path.dirname(argv[0]))
    words = [prog, *(a for a in argv[1:2] if not a.startswith("-"))]
    return f"pid {os.getpid()} {' '.join(words)}"[:80]


# Hubs running in this process, by address: a bus opened on one of them attaches directly.
_LOCAL_HUBS: dict[Address, TcpHub] = {}
_LOCAL_HUBS_LOCK = threading.Lock()
_OPEN_BUSES: weakref.WeakSet[TcpBus] = weakref.WeakSet()


def register_local_hub(hub: TcpHub) -> None:
    with _LOCAL_HUBS_LOCK:
        _LOCAL_HUBS[hub.address] = hub


def unregister_local_hub(hub: TcpHub) -> None:
    with _LOCAL_HUBS_LOCK:
        if _LOCAL_HUBS.get(hub.address) is hub:
            del _LOCAL_HUBS[hub.address]


def local_hub(address: Address) -> TcpHub | None:
    """The hub serving ``address`` in this process, if one does."""
    with _LOCAL_HUBS_LOCK:
        return _LOCAL_HUBS.get(address)


def open_tcp_buses() -> list[TcpBus]:
    """The ``berthil-tcp`` buses of this process not shut down yet (for leak checks)."""
    return [bus for bus in list(_OPEN_BUSES) if not bus._is_shutdown]


class Link(Protocol):
    """One peer's connection to the hub: bytes out, chunks of whole records in."""

    def send(self, data: bytes, timeout_s: float | None) -> None: ...
    def read(self, timeout_s: float | None) -> bytes | None: ...
    def close(self) -> None: ...


class SocketLink:
    """A TCP connection to a hub in another process (non-blocking socket, ``TCP_NODELAY``)."""

    def __init__(self, address: Address, name: str, *, receive_own: bool, timeout_s: float):
        self.address = address
        self._send_lock = threading.Lock()
        self._closing = False
        try:
            sock = socket.create_connection((address.host, address.port), timeout=timeout_s)
        except ConnectionRefusedError as exc:
            raise TcpHubUnreachableError(
                address,
                "connection refused",
                f"no {INTERFACE} hub listens on {address} (connection refused); {START_HINT}",
            ) from exc
        except OSError as exc:
            raise TcpHubUnreachableError(
                address,
                f"{type(exc).__name__}: {exc}",
                f"cannot reach the {INTERFACE} hub at {address} ({type(exc).__name__}: {exc});"
                f" {START_HINT}",
            ) from exc
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.sendall(encode_hello(name, receive_own=receive_own))
            reply = bytearray()
            deadline = time.monotonic() + timeout_s
            while len(reply) < HELLO_REPLY_SIZE:
                sock.settimeout(max(deadline - time.monotonic(), 1e-3))
                part = sock.recv(HELLO_REPLY_SIZE - len(reply))
                if not part:
                    break
                reply += part
        except TimeoutError as exc:
            sock.close()
            raise TcpHubUnreachableError(
                address,
                "no answer to the hello",
                f"{address} accepted the connection but did not answer as a {INTERFACE} hub"
                f" within {timeout_s:g} s (another program on that port?); {START_HINT}",
            ) from exc
        except OSError as exc:
            sock.close()
            raise TcpHubUnreachableError(address, f"{type(exc).__name__}: {exc}", None) from exc
        try:
            version, status = decode_hello_reply(reply)
        except WireError as exc:
            sock.close()
            raise TcpHubUnreachableError(
                address, f"{exc} (another program on that port?)", None
            ) from exc
        if status != STATUS_OK or version != VERSION:
            sock.close()
            raise TcpHubUnreachableError(
                address, f"the hub refused this peer (hub version {version}, ours {VERSION})"
            )
        sock.setblocking(False)
        self.sock = sock

    def send(self, data: bytes, timeout_s: float | None) -> None:
        sock = self.sock
        with self._send_lock:
            try:
                # A hub that went away has left an end-of-file here: report it now, not
                # one send later (the first write into a closed connection succeeds).
                if sock.recv(1, socket.MSG_PEEK) == b"":
                    raise self._lost("the hub closed the connection")
            except BlockingIOError:
                pass
            except OSError as exc:
                raise self._lost(f"{type(exc).__name__}: {exc}") from exc
            view = memoryview(data)
            deadline = None
            while view:
                try:
                    n = sock.send(view)
                except BlockingIOError:
                    n = 0
                except OSError as exc:
                    raise self._lost(f"{type(exc).__name__}: {exc}") from exc
                view = view[n:]
                if not view:
                    return
                if deadline is None:
                    deadline = time.monotonic() + (
                        SEND_TIMEOUT_S if timeout_s is None else timeout_s
                    )
                left = deadline - time.monotonic()
                if left <= 0.0 or not _wait(sock, left, write=True):
                    raise can.CanOperationError(
                        f"{INTERFACE} bus {self.address}: send timed out, {len(view)} bytes"
                        " not taken (the hub does not read)"
                    )

    def read(self, timeout_s: float | None) -> bytes | None:
        sock = self.sock
        try:
            try:
                data = sock.recv(READ_SIZE)
            except BlockingIOError:
                if timeout_s is not None and timeout_s <= 0.0:
                    return None
                if not _wait(sock, timeout_s, write=False):
                    return None
                data = sock.recv(READ_SIZE)
        except BlockingIOError:
            return None
        except OSError as exc:
            if self._closing:
                return None
            raise self._lost(f"{type(exc).__name__}: {exc}") from exc
        if not data:
            if self._closing:
                return None
            raise self._lost("the hub closed the connection")
        return data

    def _lost(self, reason: str) -> TcpBusClosedError:
        return TcpBusClosedError(
            self.address,
            reason,
            f"{INTERFACE} bus {self.address}: connection to the hub lost ({reason}); did the"
            " process hosting it (berthil emulate / berthil bus serve) end?",
        )

    def close(self) -> None:
        self._closing = True
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)  # wakes a thread waiting in read()
        self.sock.close()


def _wait(sock: socket.socket, timeout_s: float | None, *, write: bool) -> bool:
    """Wait until ``sock`` is readable (or writable); True if it is, False on timeout or
    when another thread closed it."""
    fd = sock.fileno()
    if fd < 0:
        return False
    try:
        if fd < _FD_SETSIZE:  # select: microsecond timeouts (poll and epoll: milliseconds)
            ready = (
                select.select([], [fd], [], timeout_s)
                if write
                else select.select([fd], [], [], timeout_s)
            )
            return bool(ready[0] or ready[1])
        poller = select.poll()
        poller.register(fd, select.POLLOUT if write else select.POLLIN)
        ms = None if timeout_s is None else max(1, int(timeout_s * 1000.0 + 0.999))
        return bool(poller.poll(ms))
    except (OSError, ValueError) as exc:
        if sock.fileno() < 0 or getattr(exc, "errno", None) == errno.EBADF:
            return False
        raise


_FD_SETSIZE = 1024


class TcpBus(can.BusABC):
    """A python-can bus on a berthil TCP hub (see the module docstring).

    Args:
        channel: the hub's address, ``"127.0.0.1:47230"`` (also ``"tcp://host:port"``,
            ``":port"``; None: 127.0.0.1:47230).
        can_filters: python-can filters, applied in software.
        receive_own_messages: the hub echoes this bus's frames back in bus order.
        connect_timeout_s: longest wait at open for the hub to answer [s].
        attach_in_process: False: always a TCP connection, even to a hub in this
            process (for measurements).
        name: how this peer introduces itself in the hub's log (default: pid and
            program).
        **kwargs: python-can's generic options (``bitrate``, ``fd``, ``single_handle``,
            ...) are accepted and ignored (a TCP bus has no bit rate); any other
            keyword is logged as a warning and ignored.

    Raises:
        TcpHubUnreachableError: no hub answered at ``channel``.
        ValueError: ``channel`` is not an address.
    """

    def __init__(
        self,
        channel: object = None,
        can_filters: Any = None,
        *,
        receive_own_messages: bool = False,
        connect_timeout_s: float = CONNECT_TIMEOUT_S,
        attach_in_process: bool = True,
        name: str | None = None,
        **kwargs: object,
    ) -> None:
        unknown = sorted(set(kwargs) - _PYTHON_CAN_OPTIONS)
        if unknown:
            log.warning("%s: ignoring unknown option(s) %s", INTERFACE, ", ".join(unknown))
        self.address = parse_address(channel)
        self.channel = str(self.address)
        self.receive_own_messages = receive_own_messages
        self._pending: deque[can.Message] = deque()
        self._buf = bytearray()
        self._recv_lock = threading.Lock()
        self._closed_reason: str | None = None
        hub = local_hub(self.address) if attach_in_process else None
        peer = name or peer_name()
        self._link: Link
        if hub is not None:
            self._link = hub.attach(peer, receive_own=receive_own_messages)
            self.channel_info = f"{INTERFACE} {self.address} (in-process hub)"
        else:
            self._link = SocketLink(
                self.address, peer, receive_own=receive_own_messages, timeout_s=connect_timeout_s
            )
            self.channel_info = f"{INTERFACE} {self.address}"
        super().__init__(channel=self.channel, can_filters=can_filters)
        _OPEN_BUSES.add(self)

    # ------------------------------------------------------------------ send

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put ``msg`` on the bus (every other peer gets it).

        Raises:
            TcpBusClosedError: the hub is gone.
            can.CanOperationError: the bus is shut down, or the hub took no bytes
                within ``timeout`` (default 5 s).
        """
        self._check_open()
        self._link.send(_encode(msg), timeout)

    def send_batch(self, msgs: Iterable[can.Message], timeout: float | None = None) -> None:
        """Put ``msgs`` on the bus in order, in one write (e.g. the answers to one SYNC)."""
        self._check_open()
        data = b"".join(_encode(m) for m in msgs)
        if data:
            self._link.send(data, timeout)

    # ------------------------------------------------------------------ receive

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        with self._recv_lock:
            if self._pending and not self._is_shutdown:
                return self._pending.popleft(), False
            self._check_open()
            chunk = self._link.read(timeout)
            if chunk is None:
                return None, False
            self._ingest(chunk)
            if self._pending:
                return self._pending.popleft(), False
            self._check_open()  # a control record: the hub said why it closes
            return None, False

    def _ingest(self, chunk: bytes) -> None:
        buf = self._buf
        buf += chunk
        try:
            records, used = decode_records(buf)
        except WireError as exc:
            self._closed_reason = f"bytes from the hub out of step: {exc}"
            self._link.close()
            raise TcpBusClosedError(self.address, self._closed_reason) from exc
        del buf[:used]
        stamp = time.time()  # noqa: TID251  (python-can's time base, as the virtual bus)
        channel = self.channel
        append = self._pending.append
        for flags, dlc, arbitration_id, data in records:
            if flags & FLAG_CONTROL:
                self._closed_reason = data.decode("utf-8", "replace")
                break
            append(
                can.Message(
                    timestamp=stamp,
                    arbitration_id=arbitration_id,
                    is_extended_id=bool(flags & FLAG_EXTENDED),
                    is_remote_frame=bool(flags & FLAG_REMOTE),
                    is_error_frame=bool(flags & FLAG_ERROR),
                    channel=channel,
                    dlc=dlc,
                    data=data,
                    is_fd=bool(flags & FLAG_FD),
                    is_rx=not flags & FLAG_ECHO,
                    bitrate_switch=bool(flags & FLAG_BRS),
                    error_state_indicator=bool(flags & FLAG_ESI),
                    check=False,
                )
            )

    # ------------------------------------------------------------------ state

    def _check_open(self) -> None:
        if self._is_shutdown:
            raise can.CanOperationError(f"{INTERFACE} bus {self.address} is shut down")
        if self._closed_reason is not None:
            raise TcpBusClosedError(
                self.address,
                self._closed_reason,
                f"{INTERFACE} bus {self.address}: the hub closed the connection:"
                f" {self._closed_reason}",
            )

    def shutdown(self) -> None:
        """Leave the bus (frames not yet read are dropped); safe to call twice."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._link.close()
        _OPEN_BUSES.discard(self)


def _encode(msg: can.Message) -> bytes:
    flags = (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
        | (FLAG_FD if msg.is_fd else 0)
        | (FLAG_BRS if msg.bitrate_switch else 0)
        | (FLAG_ESI if msg.error_state_indicator else 0)
    )
    try:
        return encode_frame(flags, msg.arbitration_id, msg.data, msg.dlc)
    except WireError as exc:
        raise can.CanOperationError(f"{INTERFACE}: cannot send {msg!r}: {exc}") from exc


__all__ = [
    "CONNECT_TIMEOUT_S",
    "INTERFACE",
    "SocketLink",
    "TcpBus",
    "TcpBusClosedError",
    "TcpBusError",
    "TcpHubError",
    "TcpHubUnreachableError",
    "open_tcp_buses",
]
