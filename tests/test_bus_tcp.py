"""The berthil-tcp bus: a python-can bus across processes through a TCP hub on 127.0.0.1.

Peers are real TCP connections (``attach_in_process=False``) to a hub in this process,
or attached to it in-process; the hub's death is a hub in a subprocess killed with
SIGKILL. What is stated: frames arrive complete and in order, every peer sees every
other's frames, a lost hub is a typed error on the next send and recv, a missing hub
is an error that says how to start one, slow peers are disconnected with a reason
(never silently skipped), shutdown is safe twice and wakes a blocked reader.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import struct
import threading
import time
from collections.abc import Iterator

import can
import canopen
import pytest
from tcp_helpers import Proc, free_port

from berthil.bus import BusError, open_bus
from berthil.bus.tcp import (
    TcpBus,
    TcpBusClosedError,
    TcpHubError,
    TcpHubUnreachableError,
)
from berthil.bus.tcp_hub import TcpHub
from berthil.bus.tcp_wire import (
    FLAG_CONTROL,
    HELLO_REPLY_SIZE,
    decode_records,
    encode_control,
    encode_frame,
    encode_hello,
)
from berthil.config import load_config

COUNTER = struct.Struct("<I")


def frame(arbitration_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


@pytest.fixture
def hub() -> Iterator[TcpHub]:
    events: list[str] = []
    with TcpHub("127.0.0.1:0", on_event=events.append) as h:
        h.events = events  # type: ignore[attr-defined]
        yield h


@contextlib.contextmanager
def peers(hub: TcpHub, n: int, **kwargs: object) -> Iterator[list[TcpBus]]:
    """``n`` peers connected over TCP (not attached in-process), shut down afterwards."""
    buses: list[TcpBus] = []
    try:
        for k in range(n):
            buses.append(
                TcpBus(str(hub.address), attach_in_process=False, name=f"peer{k}", **kwargs)  # type: ignore[arg-type]
            )
        wait_until(lambda: len(hub.peers()) >= n)
        yield buses
    finally:
        for bus in buses:
            bus.shutdown()


def wait_until(predicate: object, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.002)


def recv_all(bus: can.BusABC, count: int, timeout_s: float = 2.0) -> list[can.Message]:
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < count:
        msg = bus.recv(max(deadline - time.monotonic(), 0.0))
        if msg is None:
            break
        out.append(msg)
    return out


# --------------------------------------------------------------------------- delivery


def test_a_burst_of_10000_frames_arrives_complete_and_in_order(hub: TcpHub) -> None:
    local = TcpBus(str(hub.address))  # attached in-process
    try:
        assert "in-process" in local.channel_info
        with peers(hub, 2) as (tx, rx):
            for k in range(10_000):
                tx.send(frame(0x100 + k % 0x400, COUNTER.pack(k)))
            for bus in (rx, local):
                got = recv_all(bus, 10_000)
                assert [COUNTER.unpack(m.data)[0] for m in got] == list(range(10_000))
                assert [m.arbitration_id for m in got[:3]] == [0x100, 0x101, 0x102]
                assert all(m.is_rx and m.dlc == 4 and not m.is_extended_id for m in got)
                assert bus.recv(0.01) is None  # nothing more, nothing twice
    finally:
        local.shutdown()


def test_every_peer_sees_every_other_peers_frames_in_one_order(hub: TcpHub) -> None:
    local = TcpBus(str(hub.address), receive_own_messages=True)
    try:
        with peers(hub, 2) as (a, b):
            a.send(frame(0x181, b"a"))
            b.send(frame(0x182, b"b"))
            local.send(frame(0x183, b"c"))
            got_a = [m.arbitration_id for m in recv_all(a, 2)]
            got_b = [m.arbitration_id for m in recv_all(b, 2)]
            got_local = recv_all(local, 3)
            assert sorted(got_a) == [0x182, 0x183]  # not its own
            assert sorted(got_b) == [0x181, 0x183]
            order = [m.arbitration_id for m in got_local]
            assert sorted(order) == [0x181, 0x182, 0x183]  # its own too: receive_own_messages
            assert [m.is_rx for m in got_local] == [m.arbitration_id != 0x183 for m in got_local]
            # one order for everybody: each peer's view is the hub's order minus its own frames
            assert got_a == [i for i in order if i != 0x181]
            assert got_b == [i for i in order if i != 0x182]
            for bus in (a, b, local):
                assert bus.recv(0.01) is None
    finally:
        local.shutdown()


def test_remote_extended_and_fd_frames_keep_their_flags(hub: TcpHub) -> None:
    with peers(hub, 2) as (a, b):
        a.send(
            can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, is_remote_frame=True, dlc=3)
        )
        a.send(
            can.Message(
                arbitration_id=0x123,
                is_extended_id=False,
                is_fd=True,
                bitrate_switch=True,
                data=bytes(range(64)),
            )
        )
        rtr, fd = recv_all(b, 2)
        assert (rtr.arbitration_id, rtr.is_extended_id, rtr.is_remote_frame, rtr.dlc) == (
            0x1ABCDE,
            True,
            True,
            3,
        )
        assert (fd.is_fd, fd.bitrate_switch, bytes(fd.data)) == (True, True, bytes(range(64)))
        assert fd.channel == str(hub.address)


def test_recv_honours_its_timeout_and_the_filters(hub: TcpHub) -> None:
    with peers(hub, 1, can_filters=[{"can_id": 0x181, "can_mask": 0x7FF}]) as (rx,):
        tx = TcpBus(str(hub.address), attach_in_process=False)
        try:
            wait_until(lambda: len(hub.peers()) == 2)
            t0 = time.monotonic()
            assert rx.recv(0.05) is None
            assert 0.045 <= time.monotonic() - t0 < 0.5
            tx.send(frame(0x182))
            tx.send(frame(0x181, b"\x01"))
            got = rx.recv(1.0)
            assert got is not None and got.arbitration_id == 0x181
            rx.set_filters([{"can_id": 0x700, "can_mask": 0x780}])
            tx.send(frame(0x181))
            tx.send(frame(0x701, b"\x05"))
            got = rx.recv(1.0)
            assert got is not None and got.arbitration_id == 0x701
            stamp = got.timestamp
            assert abs(stamp - time.time()) < 1.0  # noqa: TID251  (python-can's time base)
        finally:
            tx.shutdown()


def test_python_can_and_canopen_open_it_by_name(
    hub: TcpHub, caplog: pytest.LogCaptureFixture
) -> None:
    # python-can's tools pass options such as bitrate and single_handle to every backend.
    with can.Bus(
        interface="berthil-tcp", channel=str(hub.address), bitrate=1_000_000, single_handle=True
    ) as bus:
        assert isinstance(bus, TcpBus)
    with caplog.at_level(logging.WARNING, logger="berthil.bus.tcp"):
        TcpBus(str(hub.address), recieve_own_messages=True).shutdown()  # a typo
    assert "ignoring unknown option(s) recieve_own_messages" in caplog.text
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05
    network.connect(interface="berthil-tcp", channel=str(hub.address))
    try:
        with peers(hub, 1) as (other,):
            network.sync.transmit()
            got = other.recv(1.0)
            assert got is not None and got.arbitration_id == 0x080
    finally:
        network.disconnect()
    cfg = load_config(overrides=["bus.interface=berthil-tcp", f"bus.channel={hub.address}"])
    with open_bus(cfg.bus) as bus, peers(hub, 1) as (other,):
        assert isinstance(bus, TcpBus)
        other.send(frame(0x181, bytes(8)))  # TPDO1 of node 1: passes the master filters
        other.send(frame(0x201, bytes(4)))  # an RPDO1: filtered out for the master
        other.send(frame(0x701, b"\x05"))
        assert [m.arbitration_id for m in recv_all(bus, 2)] == [0x181, 0x701]


def test_two_in_process_readers_are_both_served(hub: TcpHub) -> None:
    a = TcpBus(str(hub.address))
    b = TcpBus(str(hub.address))
    got: dict[str, list[int]] = {"a": [], "b": []}

    def read(bus: TcpBus, key: str) -> None:
        got[key] += [COUNTER.unpack(m.data)[0] for m in recv_all(bus, 200, timeout_s=3.0)]

    threads = [threading.Thread(target=read, args=(bus, k)) for bus, k in ((a, "a"), (b, "b"))]
    try:
        with peers(hub, 1) as (tx,):
            for t in threads:
                t.start()
            for k in range(200):
                tx.send(frame(0x300, COUNTER.pack(k)))
                if k % 50 == 0:
                    time.sleep(0.01)  # let the readers come and go
            for t in threads:
                t.join(5.0)
        assert got == {"a": list(range(200)), "b": list(range(200))}
    finally:
        a.shutdown()
        b.shutdown()


# --------------------------------------------------------------------------- failures


def test_a_killed_hub_is_a_typed_error_on_the_next_send_and_recv() -> None:
    port = free_port()
    address = f"127.0.0.1:{port}"
    proc = Proc.berthil(
        "bus", "serve", "--set", "bus.interface=berthil-tcp", "--set", f"bus.channel={address}"
    )
    try:
        proc.wait_for("serving the berthil-tcp bus")
        with TcpBus(address) as a, TcpBus(address) as b:
            a.send(frame(0x80))
            assert b.recv(1.0) is not None
            proc.proc.kill()  # SIGKILL: no goodbye from the hub
            proc.proc.wait(5)
            with pytest.raises(TcpBusClosedError, match=f"{address}.*connection to the hub lost"):
                a.recv(1.0)
            with pytest.raises(TcpBusClosedError) as err:  # the first send after the death
                b.send(frame(0x80))
            assert err.value.address == address
            assert isinstance(err.value, can.CanOperationError)
            with pytest.raises(TcpBusClosedError):
                b.recv(0.1)
    finally:
        proc.close()


def test_a_hub_that_shuts_down_says_so_to_every_peer(hub: TcpHub) -> None:
    local = TcpBus(str(hub.address))
    try:
        with peers(hub, 1) as (a,):
            a.send(frame(0x80))
            got = local.recv(1.0)
            assert got is not None and got.arbitration_id == 0x80
            hub.close()
            hub.close()  # safe twice
            assert not hub.running
            for bus in (a, local):
                with pytest.raises(TcpBusClosedError, match=f"{hub.address}.*shut down"):
                    bus.recv(1.0)
                with pytest.raises(TcpBusClosedError):
                    bus.send(frame(0x80))
    finally:
        local.shutdown()
        local.shutdown()


def test_a_peer_that_leaves_is_silence_for_the_others(hub: TcpHub) -> None:
    with peers(hub, 3) as (a, b, c):
        b.shutdown()
        wait_until(lambda: len(hub.peers()) == 2)
        a.send(frame(0x181))
        got = c.recv(1.0)
        assert got is not None and got.arbitration_id == 0x181
        assert any("peer left: peer1" in e for e in hub.events)  # type: ignore[attr-defined]
        raw = socket.create_connection(("127.0.0.1", hub.address.port))
        raw.sendall(encode_hello("raw", receive_own=False))
        wait_until(lambda: len(hub.peers()) == 3)
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        raw.close()  # a reset, as when a process dies
        wait_until(lambda: len(hub.peers()) == 2)
        c.send(frame(0x182))
        got = a.recv(1.0)
        assert got is not None and got.arbitration_id == 0x182


def test_no_hub_is_an_error_naming_the_address_and_how_to_start_one() -> None:
    address = f"127.0.0.1:{free_port()}"
    with pytest.raises(TcpHubUnreachableError) as err:
        can.Bus(interface="berthil-tcp", channel=address)
    text = str(err.value)
    assert f"no berthil-tcp hub listens on {address}" in text
    assert "berthil emulate -c config/hardware/tcp_loopback.yaml" in text
    assert "berthil bus serve" in text
    assert isinstance(err.value, can.CanInitializationError)
    cfg = load_config(overrides=["bus.interface=berthil-tcp", f"bus.channel={address}"])
    with pytest.raises(BusError, match=f"no berthil-tcp hub listens on {address}"):
        open_bus(cfg.bus)


def test_a_program_on_the_port_that_is_not_a_hub_is_named_as_such() -> None:
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        address = f"127.0.0.1:{server.getsockname()[1]}"

        def answer(reply: bytes) -> None:
            conn, _ = server.accept()
            # until the bus gives up and closes (a reset: it had unread bytes)
            with conn, contextlib.suppress(ConnectionResetError):
                conn.recv(100)
                conn.sendall(reply)
                while conn.recv(100):
                    pass

        t = threading.Thread(target=answer, args=(b"HTTP/1.1 400 Bad Request\r\n",))
        t.start()
        with pytest.raises(TcpHubUnreachableError, match="not a berthil TCP bus hub"):
            TcpBus(address)
        t.join()
        t = threading.Thread(target=answer, args=(b"",))
        t.start()
        with pytest.raises(TcpHubUnreachableError, match=r"did not answer .* within 0.1 s"):
            TcpBus(address, connect_timeout_s=0.1)
        t.join()


def test_a_peer_that_does_not_read_is_disconnected_with_the_reason_not_skipped() -> None:
    with TcpHub("127.0.0.1:0", max_backlog_bytes=65_536, send_buffer_bytes=16_384) as hub:
        slow = socket.socket()
        slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        slow.connect(("127.0.0.1", hub.address.port))
        slow.sendall(encode_hello("slow", receive_own=False))
        assert len(slow.recv(HELLO_REPLY_SIZE)) == HELLO_REPLY_SIZE
        try:
            with peers(hub, 2) as (tx, rx):
                wait_until(lambda: len(hub.peers()) == 3)
                batch = [frame(0x181, COUNTER.pack(k) * 2) for k in range(1000)]
                for _ in range(20):  # 20,000 frames, 280 kB: far more than the buffers
                    tx.send_batch(batch)
                    assert len(recv_all(rx, 1000)) == 1000  # the others go on
                wait_until(lambda: len(hub.peers()) == 2)
            # the slow peer still gets everything before the hub's reason, then the end
            slow.settimeout(5.0)
            buf = bytearray()
            while chunk := slow.recv(1 << 20):
                buf += chunk
            records, used = decode_records(buf)
            assert used == len(buf)
            assert records[-1].flags == FLAG_CONTROL
            assert b"fell more than 65536 bytes behind" in records[-1].data
            counts = [COUNTER.unpack_from(r.data)[0] for r in records[:-1]]
            assert counts == [k % 1000 for k in range(len(counts))]  # in order, none skipped
        finally:
            slow.close()


def test_the_hub_refuses_a_wrong_version_and_a_peer_forging_control_records(hub: TcpHub) -> None:
    with socket.create_connection(("127.0.0.1", hub.address.port)) as raw:
        raw.settimeout(2.0)
        raw.sendall(b"BTCP" + bytes((99, 0, 1)) + b"x")
        reply = b""
        while chunk := raw.recv(4096):
            reply += chunk
        assert reply[:6] == b"BTCP\x01\x01"  # version 1, status refused
        (record,), _ = decode_records(reply[6:])
        assert record.data == b"protocol version 99, this hub speaks 1"
    with (
        peers(hub, 1) as (other,),
        socket.create_connection(("127.0.0.1", hub.address.port)) as raw,
    ):
        raw.settimeout(2.0)
        raw.sendall(encode_hello("forger", receive_own=False))
        assert raw.recv(HELLO_REPLY_SIZE) == b"BTCP\x01\x00"
        raw.sendall(encode_frame(0, 0x80, b"", 0) + encode_control("forged"))
        reply = b""
        while chunk := raw.recv(4096):
            reply += chunk
        assert b"control record from a peer" in reply
        assert other.recv(0.2) is None  # nothing of the forger's chunk was forwarded


def test_a_second_hub_on_a_port_in_use_says_so(hub: TcpHub) -> None:
    with pytest.raises(TcpHubError, match=f"{hub.address} is in use.*bus.channel=127.0.0.1:PORT"):
        TcpHub(str(hub.address)).start()


def test_shutdown_is_safe_twice_and_wakes_a_blocked_reader(hub: TcpHub) -> None:
    for attach in (False, True):
        bus = TcpBus(str(hub.address), attach_in_process=attach)
        result: list[object] = []

        def read(b: TcpBus = bus, out: list[object] = result) -> None:
            try:
                out.append(b.recv(5.0))
            except can.CanOperationError as exc:
                out.append(exc)

        t = threading.Thread(target=read)
        t.start()
        time.sleep(0.05)
        t0 = time.monotonic()
        bus.shutdown()
        bus.shutdown()
        t.join(2.0)
        assert not t.is_alive() and time.monotonic() - t0 < 1.0, attach
        assert result and (result[0] is None or "shut down" in str(result[0])), result
        with pytest.raises(can.CanOperationError, match="shut down"):
            bus.recv(0.0)
        with pytest.raises(can.CanOperationError, match="shut down"):
            bus.send(frame(0x80))
    wait_until(lambda: hub.peers() == [])


def test_a_chunk_queued_at_the_hand_over_is_not_held_until_the_timeout(hub: TcpHub) -> None:
    """White box: the poller queues a reader's chunk and hands the sockets over; the reader
    must take the chunk, not wait on the quiet sockets for its whole timeout."""
    port = hub.attach("reader", receive_own=False)
    chunk = encode_frame(0, 0x181, b"", 0)
    result: list[bytes | None] = []
    reader = threading.Thread(target=lambda: result.append(port.read(5.0)))
    wake = hub._wake_r
    assert wake is not None
    try:
        assert port.read(0.0) is None  # an in-process reader: the hub thread hands over...
        assert hub._poll_lock.acquire(timeout=5.0)  # ... and this thread takes its place
        try:
            hub._poll_owner = hub._hub_ident
            hub._handover = False
            reader.start()
            asked = time.monotonic() + 5.0  # the reader asks for the sockets and waits for them
            while not hub._handover and time.monotonic() < asked:
                time.sleep(0.001)
            assert hub._handover
            time.sleep(0.01)
            port.deliver(chunk)  # a frame for it came in on this poll round
            time.sleep(0.01)
            with contextlib.suppress(BlockingIOError):
                wake.recv(4096)  # the hand-over request was read
            hub._poll_owner = None
        finally:
            hub._poll_lock.release()
        t0 = time.monotonic()
        reader.join(2.0)
        assert result == [chunk]
        assert time.monotonic() - t0 < 1.0
    finally:
        port.close()
        if reader.ident is not None:  # started (an assertion may fail before)
            reader.join(6.0)
