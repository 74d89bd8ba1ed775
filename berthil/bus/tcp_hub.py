"""The hub of the berthil TCP bus: every frame one peer sends goes to every other peer.

:class:`TcpHub` listens on a TCP address (127.0.0.1:47230 unless told otherwise),
accepts ``berthil-tcp`` buses (:class:`~berthil.bus.tcp.TcpBus`) from any process and
forwards each whole record it reads from one of them to all the others, in one
order for everybody. One thread (``berthil-tcp-hub``) waits on the sockets; a bus
opened in the hub's own process on its address is attached directly
(:class:`LocalPort`): its frames go out to the sockets from the sending thread
itself, and the hub thread hands it what the others send.

Who waits on the sockets: while a bus in the hub's process is in ``recv``, that bus's
thread polls them itself (a frame for it then costs one thread wake-up, not two: a
hand-off from the hub thread to it costs ~50-100 us on these machines), and the hub
thread sleeps; it takes over when no in-process reader has been in ``recv`` for
:data:`HANDOVER_S`, and hands back when one comes again.

No frame is dropped: a peer whose backlog passes ``max_backlog_bytes`` (it does
not read) is disconnected with a control record saying so, and the others go on.
``berthil emulate`` on the ``berthil-tcp`` interface hosts one; ``berthil bus serve``
runs one alone.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import logging
import math
import queue
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from berthil.bus.tcp import (
    INTERFACE,
    TcpBusClosedError,
    TcpHubError,
    register_local_hub,
    unregister_local_hub,
)
from berthil.bus.tcp_wire import (
    STATUS_OK,
    STATUS_REFUSED,
    VERSION,
    Address,
    WireError,
    complete_length,
    decode_hello,
    encode_control,
    encode_hello_reply,
    mark_echo,
    parse_address,
    record_boundary,
)
from berthil.scheduling import set_realtime

if TYPE_CHECKING:
    from berthil.config.schema import BusConfig

log = logging.getLogger(__name__)

THREAD_NAME = "berthil-tcp-hub"
MAX_BACKLOG_BYTES = 4 * 1024 * 1024
"""Bytes a socket peer may fall behind before the hub disconnects it."""
MAX_LOCAL_CHUNKS = 65_536
"""Reads an in-process peer may fall behind before the hub disconnects it."""
READ_SIZE = 262_144
HANDOVER_S = 0.002
"""How long the hub thread leaves the sockets to an in-process reader that has left
``recv`` before it polls them itself again [s] (the longest a relay between other
peers waits while that reader handles a frame)."""
CLOSE_WAIT_S = 5.0
CLOSE_LINGER_S = 5.0
"""How long a disconnected peer has to read the hub's reason before its socket is closed [s]."""
LINGER_POLL_S = 0.5
"""Longest wait on the sockets while a disconnected peer lingers [s]."""
"""Longest wait for the hub thread to stop [s]."""


@dataclass(frozen=True, slots=True)
class PeerInfo:
    """One peer on the hub."""

    name: str
    """What the peer called itself (pid and program by default)."""
    remote: str
    """Its TCP address, or ``"in-process"``."""


class _SocketPeer:
    __slots__ = (
        "close_by_s",
        "closing",
        "head",
        "head_off",
        "inbuf",
        "name",
        "ready",
        "receive_own",
        "remote",
        "sock",
        "tail",
    )

    def __init__(self, sock: socket.socket, remote: str) -> None:
        self.sock = sock
        self.remote = remote
        self.name = "?"
        self.ready = False
        self.receive_own = False
        self.closing: str | None = None
        """Why the hub disconnects this peer (once the bytes queued for it are out)."""
        self.close_by_s = math.inf
        self.inbuf = bytearray()
        # Bytes queued for the peer: ``head`` (from a record boundary; its first
        # ``head_off`` bytes are written), then ``tail`` (whole records).
        self.head = b""
        self.head_off = 0
        self.tail = bytearray()

    def pending(self) -> int:
        """Bytes queued for this peer, not yet taken by its socket."""
        return len(self.head) - self.head_off + len(self.tail)

    def truncate(self, last: bytes) -> None:
        """Drop what is queued, except the rest of a record partly written; then ``last``."""
        if self.head_off == 0:
            self.head = b""
        else:  # the stream must not break inside a record
            self.head = self.head[: record_boundary(self.head, self.head_off)]
        self.tail = bytearray(last)

    def flush(self) -> None:
        """Write what the socket takes (raises OSError as ``send`` does)."""
        while True:
            if self.head_off < len(self.head):
                try:
                    n = self.sock.send(memoryview(self.head)[self.head_off :])
                except BlockingIOError:
                    return
                self.head_off += n
                if self.head_off < len(self.head):
                    return
            if not self.tail:
                self.head, self.head_off = b"", 0
                return
            self.head, self.head_off, self.tail = bytes(self.tail), 0, bytearray()


class LocalPort:
    """A bus in the hub's own process, attached without a socket.

    The :class:`~berthil.bus.tcp.Link` of such a :class:`~berthil.bus.tcp.TcpBus`.
    """

    def __init__(self, hub: TcpHub, name: str, *, receive_own: bool) -> None:
        self.hub = hub
        self.name = name
        self.receive_own = receive_own
        self.closed_reason: str | None = None
        self._queue: queue.SimpleQueue[bytes] = queue.SimpleQueue()

    def deliver(self, chunk: bytes) -> None:
        """Queue ``chunk`` for this port (under the hub's lock)."""
        if self.closed_reason is not None:
            return
        if self._queue.qsize() >= MAX_LOCAL_CHUNKS:
            self.drop(f"this peer fell {MAX_LOCAL_CHUNKS} reads behind and was disconnected")
            return
        self._queue.put(chunk)

    def drop(self, reason: str) -> None:
        """Close from the hub's side: the port's next read raises ``reason``."""
        if self.closed_reason is None:
            self.closed_reason = reason
            self._queue.put(encode_control(reason))

    def send(self, data: bytes, timeout_s: float | None) -> None:
        if self.closed_reason is not None:
            raise TcpBusClosedError(
                self.hub.address,
                self.closed_reason,
                f"{INTERFACE} bus {self.hub.address}: the in-process hub closed this"
                f" peer: {self.closed_reason}",
            )
        self.hub.publish(self, data)

    def read(self, timeout_s: float | None) -> bytes | None:
        return self.hub.lead_read(self, timeout_s)

    def take(self) -> bytes | None:
        """A queued chunk, or None at once."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def wait(self, timeout_s: float | None) -> bytes | None:
        """A queued chunk, waiting up to ``timeout_s`` (None: for ever) for one."""
        try:
            if timeout_s is not None and timeout_s <= 0.0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def close(self) -> None:
        self.hub.detach(self)
        if self.closed_reason is None:
            self.closed_reason = "this peer shut down"
        self._queue.put(b"")  # wakes a thread waiting in read() on the queue...
        self.hub._wake()  # ... or polling the sockets


class TcpHub:
    """A TCP hub for ``berthil-tcp`` buses (see the module docstring).

    Args:
        channel: the address to listen on, as a bus channel (``"127.0.0.1:47230"``;
            port 0: any free port, read :attr:`address` after :meth:`start`).
        max_backlog_bytes: bytes a socket peer may fall behind (beyond what the kernel
            buffers) before it is disconnected.
        send_buffer_bytes: the kernel's send buffer per peer socket (``SO_SNDBUF``);
            None: the kernel's default, grown as needed.
        on_event: called with one line per peer that joins or leaves, in the thread that
            polls the sockets then (the hub's or an in-process reader's; default: logged
            at INFO).

    Use it as a context manager, or :meth:`start` and :meth:`close` (safe twice).
    """

    def __init__(
        self,
        channel: object = None,
        *,
        max_backlog_bytes: int = MAX_BACKLOG_BYTES,
        send_buffer_bytes: int | None = None,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        try:
            self.address: Address = parse_address(channel, allow_any_port=True)
        except WireError as exc:
            raise TcpHubError(str(channel), str(exc)) from exc
        if max_backlog_bytes < 1:
            raise TcpHubError(
                self.address, f"max_backlog_bytes must be >= 1, got {max_backlog_bytes}"
            )
        self.max_backlog_bytes = max_backlog_bytes
        self.send_buffer_bytes = send_buffer_bytes
        self._on_event = on_event or (lambda text: log.info("%s", text))
        self._thread_priority: int | None = None
        self._lock = threading.Lock()
        self._sockets: list[_SocketPeer] = []
        self._locals: list[LocalPort] = []
        self._dirty: set[_SocketPeer] = set()
        self._lingering: set[_SocketPeer] = set()
        self._listener: socket.socket | None = None
        self._selector: selectors.BaseSelector | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = False
        self._closed = False
        # Polling (see the module docstring): whoever holds _poll_lock owns the selector.
        self._poll_lock = threading.Lock()
        self._poll_owner: int | None = None
        self._hub_ident: int | None = None
        self._handover = False
        self._idle = threading.Condition()
        self._local_lock = threading.Lock()
        self._local_inside = 0
        self._local_left_s = -math.inf
        self.error: BaseException | None = None
        """What stopped the hub thread, if anything did."""
        self.bytes_forwarded = 0
        """Bytes of frame records taken from peers."""
        self.peers_seen = 0

    # ------------------------------------------------------------------ life cycle

    def start(self, *, thread_priority: int | None = None) -> TcpHub:
        """Listen and serve in a thread (under ``SCHED_FIFO`` at ``thread_priority`` where
        allowed; ``None``: the default scheduler); returns ``self``.

        Raises:
            TcpHubError: the address is in use (another hub there?) or cannot be bound.
        """
        if self._closed:
            raise TcpHubError(self.address, "the hub is closed")
        if self._thread is not None:
            return self
        host = self.address.host
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listener.bind((host, self.address.port))
            listener.listen(64)
        except OSError as exc:
            listener.close()
            if exc.errno == errno.EADDRINUSE:
                raise TcpHubError(
                    self.address,
                    "address in use",
                    f"{INTERFACE} hub: {self.address} is in use (another hub, e.g. a running"
                    " `berthil emulate` or `berthil bus serve`?); stop it or choose another"
                    " port: --set bus.channel=127.0.0.1:PORT",
                ) from exc
            raise TcpHubError(self.address, f"cannot listen: {type(exc).__name__}: {exc}") from exc
        listener.setblocking(False)
        self.address = Address(host, listener.getsockname()[1])
        if not _is_loopback(host):
            log.warning(
                "%s hub listens on %s, not on loopback: any host that reaches it joins the"
                " bus (no authentication, no encryption)",
                INTERFACE,
                self.address,
            )
        self._listener = listener
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        sel = selectors.DefaultSelector()
        sel.register(listener, selectors.EVENT_READ, "listen")
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._selector = sel
        register_local_hub(self)
        self._thread_priority = thread_priority
        self._thread = threading.Thread(target=self._run, name=THREAD_NAME, daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Tell every peer the hub shuts down, disconnect them and stop; safe twice."""
        if self._closed:
            return
        self._closed = True
        unregister_local_hub(self)
        thread = self._thread
        if thread is None:
            return
        self._stop = True
        self._wake()
        with self._idle:
            self._idle.notify_all()
        thread.join(CLOSE_WAIT_S)
        if thread.is_alive():
            raise TcpHubError(
                self.address, f"the hub thread did not stop within {CLOSE_WAIT_S:g} s"
            )

    shutdown = close

    def __enter__(self) -> TcpHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def peers(self) -> list[PeerInfo]:
        """The peers on the bus now."""
        with self._lock:
            return [
                PeerInfo(p.name, p.remote) for p in self._sockets if p.ready and p.closing is None
            ] + [PeerInfo(p.name, "in-process") for p in self._locals]

    # ------------------------------------------------------------------ in-process peers

    def attach(self, name: str, *, receive_own: bool) -> LocalPort:
        """A port for a bus in this process (what :class:`~berthil.bus.tcp.TcpBus` uses)."""
        if not self.running:
            raise TcpHubError(self.address, "the hub is not running")
        port = LocalPort(self, name, receive_own=receive_own)
        with self._lock:
            self._locals.append(port)
            self.peers_seen += 1
        self._on_event(f"peer joined: {name} (in-process)")
        return port

    def detach(self, port: LocalPort) -> None:
        with self._lock:
            if port not in self._locals:
                return
            self._locals.remove(port)
        self._on_event(f"peer left: {port.name} (in-process)")

    # ------------------------------------------------------------------ forwarding

    def publish(self, sender: _SocketPeer | LocalPort, chunk: bytes) -> None:
        """Forward ``chunk`` (whole frame records) from ``sender`` to every other peer."""
        with self._lock:
            self.bytes_forwarded += len(chunk)
            for peer in self._locals:
                if peer is sender:
                    if peer.receive_own:
                        peer.deliver(mark_echo(chunk))
                else:
                    peer.deliver(chunk)
            for sp in self._sockets:
                if not sp.ready or sp.closing is not None:
                    continue
                if sp is sender:
                    if sp.receive_own:
                        self._deliver(sp, mark_echo(chunk))
                else:
                    self._deliver(sp, chunk)

    def _deliver(self, peer: _SocketPeer, chunk: bytes) -> None:
        """Write to one socket peer, or queue what it does not take (under the lock)."""
        if peer.pending():
            peer.tail += chunk
            if peer.pending() > self.max_backlog_bytes:
                self._begin_close(
                    peer,
                    f"this peer fell more than {self.max_backlog_bytes} bytes behind the bus"
                    " and was disconnected (it does not read)",
                )
            return
        try:
            n = peer.sock.send(chunk)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self._set_closing(peer, f"{type(exc).__name__}: {exc}", b"")
            return
        if n < len(chunk):
            peer.head, peer.head_off = chunk, n
            self._mark_dirty(peer)

    def _begin_close(self, peer: _SocketPeer, reason: str) -> None:
        """Disconnect ``peer``: what is queued for it is replaced by the reason (under the lock)."""
        self._set_closing(peer, reason, encode_control(reason))

    def _set_closing(self, peer: _SocketPeer, reason: str, last: bytes) -> None:
        if peer.closing is None:
            peer.closing = reason
            peer.close_by_s = time.monotonic() + CLOSE_LINGER_S
            self._lingering.add(peer)
        peer.truncate(last)
        self._mark_dirty(peer)

    def _mark_dirty(self, peer: _SocketPeer) -> None:
        self._dirty.add(peer)
        if self._poll_owner != threading.get_ident():
            self._wake()

    def _wake(self) -> None:
        if self._wake_w is not None:
            # BlockingIOError: a wake-up is already pending; OSError (EBADF): the hub has
            # closed, there is no one to wake.
            with contextlib.suppress(OSError):
                self._wake_w.send(b"\0")

    # ------------------------------------------------------------------ the thread

    def lead_read(self, port: LocalPort, timeout_s: float | None) -> bytes | None:
        """``port``'s next chunk: poll the sockets in this thread if no one else does.

        Waits up to ``timeout_s`` (None: for ever); None on timeout.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        me = threading.get_ident()
        with self._local_lock:
            self._local_inside += 1
        try:
            while True:
                chunk = port.take()
                if chunk is not None:
                    return chunk
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                if self._stop:
                    return port.wait(left)
                held = self._poll_lock.acquire(blocking=False)
                if not held and self._poll_owner in (None, self._hub_ident):
                    # The hub thread polls: ask it to hand over (it does within one wake-up).
                    self._handover = True
                    self._wake()
                    held = self._poll_lock.acquire(timeout=-1 if left is None else left)
                    if not held:
                        return port.take()
                if held:
                    try:
                        # The last poller may have queued ours just before letting go.
                        chunk = port.take()
                        if chunk is None and not self._stop:
                            self._poll_owner = me
                            self._poll_once(left)
                    finally:
                        self._poll_owner = None
                        self._poll_lock.release()
                    if chunk is None:
                        chunk = port.take()
                    if chunk is not None or left == 0.0:
                        return chunk
                else:
                    # Another in-process reader polls and queues our chunks.
                    chunk = port.wait(HANDOVER_S if left is None else min(left, HANDOVER_S))
                    if chunk is not None or left == 0.0:
                        return chunk
        finally:
            with self._local_lock:
                self._local_inside -= 1
                self._local_left_s = time.monotonic()

    def _locals_poll(self) -> bool:
        """An in-process reader is in ``recv`` or left it less than HANDOVER_S ago."""
        return self._local_inside > 0 or time.monotonic() - self._local_left_s < HANDOVER_S

    def _run(self) -> None:
        set_realtime(self._thread_priority, what="TCP bus hub thread")
        me = self._hub_ident = threading.get_ident()
        reason = f"the hub on {self.address} shut down"
        try:
            while not self._stop:
                if self._locals_poll():
                    with self._idle:
                        self._idle.wait(HANDOVER_S)
                    continue
                with self._poll_lock:
                    self._handover = False
                    self._poll_owner = me
                    try:
                        while not (self._stop or self._handover or self._locals_poll()):
                            self._poll_once(None)
                    finally:
                        self._poll_owner = None
        except BaseException as exc:  # kept in .error, logged, told to every peer
            self.error = exc
            reason = f"the hub on {self.address} failed: {type(exc).__name__}: {exc}"
            log.exception("%s", reason)
        finally:
            with self._poll_lock:
                self._close_all(reason)

    def _poll_once(self, timeout_s: float | None) -> None:
        """One round on the sockets (the caller holds ``_poll_lock``)."""
        sel, wake = self._selector, self._wake_r
        assert sel is not None and wake is not None  # set by start()
        if self._lingering:  # come back to close the peers that do not read their reason
            timeout_s = LINGER_POLL_S if timeout_s is None else min(timeout_s, LINGER_POLL_S)
        for key, mask in sel.select(timeout_s):
            if key.data == "listen":
                self._accept()
            elif key.data == "wake":
                with contextlib.suppress(BlockingIOError):
                    wake.recv(4096)
            else:
                peer: _SocketPeer = key.data
                if mask & selectors.EVENT_WRITE:
                    self._flush(peer)
                if mask & selectors.EVENT_READ and peer.closing is None:
                    self._read(peer)
        self._tidy()

    def _accept(self) -> None:
        assert self._listener is not None and self._selector is not None
        while True:
            try:
                sock, remote = self._listener.accept()
            except BlockingIOError:
                return
            except OSError as exc:  # e.g. out of file descriptors: the bus goes on without it
                log.warning("%s hub %s: accept failed: %s", INTERFACE, self.address, exc)
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.send_buffer_bytes is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer_bytes)
            peer = _SocketPeer(sock, f"{remote[0]}:{remote[1]}")
            with self._lock:
                self._sockets.append(peer)
            self._selector.register(sock, selectors.EVENT_READ, peer)

    def _read(self, peer: _SocketPeer) -> None:
        try:
            data = peer.sock.recv(READ_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:
            self._remove(peer, f"{type(exc).__name__}: {exc}")
            return
        if not data:
            self._remove(peer, "it closed the connection")
            return
        buf = peer.inbuf
        buf += data
        if not peer.ready and not self._handshake(peer):
            return
        try:
            n = complete_length(buf, allow_control=False)
        except WireError as exc:
            with self._lock:
                self._begin_close(peer, f"the hub could not read this peer's bytes: {exc}")
            return
        if n:
            chunk = bytes(buf[:n])
            del buf[:n]
            self.publish(peer, chunk)

    def _handshake(self, peer: _SocketPeer) -> bool:
        try:
            got = decode_hello(peer.inbuf)
        except WireError as exc:
            self._remove(peer, str(exc))
            return False
        if got is None:
            return False
        hello, used = got
        del peer.inbuf[:used]
        peer.name = hello.name
        peer.receive_own = hello.receive_own
        if hello.version != VERSION:
            reason = f"protocol version {hello.version}, this hub speaks {VERSION}"
            with self._lock:
                self._set_closing(
                    peer, reason, encode_hello_reply(STATUS_REFUSED) + encode_control(reason)
                )
            return False
        with self._lock:
            self._deliver(peer, encode_hello_reply(STATUS_OK))
            peer.ready = True
            self.peers_seen += 1
        self._on_event(f"peer joined: {peer.name} (from {peer.remote})")
        return True

    def _flush(self, peer: _SocketPeer) -> None:
        with self._lock:
            try:
                peer.flush()
            except OSError as exc:
                self._set_closing(peer, f"{type(exc).__name__}: {exc}", b"")
            self._dirty.add(peer)

    def _tidy(self) -> None:
        """Update write interest, and remove peers being closed once their last bytes left."""
        sel = self._selector
        assert sel is not None
        with self._lock:
            dirty, self._dirty = self._dirty, set()
            now = time.monotonic()
            overdue = [p for p in self._lingering if p.close_by_s <= now]
        for peer in overdue:
            self._remove(peer, f"{peer.closing} (it did not read that within {CLOSE_LINGER_S:g} s)")
        for peer in dirty:
            if peer not in self._sockets:
                continue
            if peer.closing is not None and not peer.pending():
                self._remove(peer, peer.closing)
                continue
            events = selectors.EVENT_READ | (selectors.EVENT_WRITE if peer.pending() else 0)
            if sel.get_key(peer.sock).events != events:
                sel.modify(peer.sock, events, peer)

    def _remove(self, peer: _SocketPeer, reason: str) -> None:
        with self._lock:
            if peer not in self._sockets:
                return
            self._sockets.remove(peer)
            self._dirty.discard(peer)
            self._lingering.discard(peer)
        if self._selector is not None:
            with contextlib.suppress(KeyError, ValueError):
                self._selector.unregister(peer.sock)
        peer.sock.close()
        if peer.ready:
            self._on_event(f"peer left: {peer.name} (from {peer.remote}): {reason}")

    def _close_all(self, reason: str) -> None:
        record = encode_control(reason)
        with self._lock:
            sockets, self._sockets = self._sockets, []
            ports, self._locals = self._locals, []
            for port in ports:
                port.drop(reason)
        for peer in sockets:
            with contextlib.suppress(OSError):
                if peer.ready:
                    peer.truncate(record)  # what it has not taken, for the reason
                    peer.flush()  # best effort: its socket may be full
            with contextlib.suppress(OSError):
                peer.sock.shutdown(socket.SHUT_RDWR)
            peer.sock.close()
        for sock in (self._listener, self._wake_r, self._wake_w):
            if sock is not None:
                sock.close()
        if self._selector is not None:
            self._selector.close()


def host_hub(
    cfg: BusConfig,
    *,
    on_event: Callable[[str], None] | None = None,
    thread_priority: int | None = None,
) -> TcpHub:
    """Start the hub the ``bus:`` config names (``bus.interface: berthil-tcp``, ``bus.channel``);
    its thread under ``SCHED_FIFO`` at ``thread_priority`` where allowed (``None``: the
    default scheduler; :func:`berthil.scheduling.set_realtime`).

    Raises:
        TcpHubError: the interface is not ``berthil-tcp``, or the address cannot be served.
    """
    if cfg.interface != INTERFACE:
        raise TcpHubError(
            str(cfg.channel),
            "not a TCP bus",
            f"bus.interface is {cfg.interface!r}: only a {INTERFACE} bus has a hub to serve"
            " (use -c config/hardware/tcp_loopback.yaml)",
        )
    return TcpHub(cfg.channel, on_event=on_event).start(thread_priority=thread_priority)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


__all__ = ["MAX_BACKLOG_BYTES", "THREAD_NAME", "LocalPort", "PeerInfo", "TcpHub", "host_hub"]
