"""The bus factory: interface/channel resolution, filters, errors, shutdown."""

from __future__ import annotations

import errno
import socket
from collections import deque
from pathlib import Path

import can
import pytest
from can.interfaces import virtual
from fake_drive import rig_config, unique_channel

from berthil.driver import (
    BusError,
    drive_to_master_filters,
    master_to_drive_filters,
    open_bus,
    resolve_bus_kwargs,
)

DRIVE_IDS = {base + n for base in (0x080, 0x180, 0x280, 0x580, 0x700) for n in (1, 2, 3, 4)}


@pytest.fixture
def no_python_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Hide the machine's python-can configuration (can.rc, env, config files)."""
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "none.conf")])
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)


def test_drive_to_master_filters_are_exact_ids_of_every_drive_to_master_frame() -> None:
    filters = drive_to_master_filters((1, 2, 3, 4))
    assert {f["can_id"] for f in filters} == DRIVE_IDS
    assert len(filters) == 20
    assert all(f["can_mask"] == 0x7FF and f["extended"] is False for f in filters)


def test_master_to_drive_filters_pass_what_the_master_sends_and_every_heartbeat() -> None:
    filters = master_to_drive_filters((1, 2, 3, 4))
    expected = {0x000, 0x080} | {b + n for b in (0x200, 0x600) for n in (1, 2, 3, 4)}
    exact = [f for f in filters if f["can_mask"] == 0x7FF]
    assert {f["can_id"] for f in exact} == expected and len(exact) == 10
    # one mask filter: the heartbeats of every node (0x700..0x77F), for the drives'
    # heartbeat consumer
    (masked,) = [f for f in filters if f["can_mask"] != 0x7FF]
    assert (masked["can_id"], masked["can_mask"], masked["extended"]) == (0x700, 0x780, False)
    cfg = rig_config(channel="x")
    kwargs = resolve_bus_kwargs(cfg.bus, role="drive")
    assert kwargs["can_filters"] == filters


def test_kwargs_from_berthil_config_win(
    no_python_can_config: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can9")
    cfg = rig_config(channel="mine")
    kwargs = resolve_bus_kwargs(cfg.bus)
    assert kwargs["interface"] == "virtual"
    assert kwargs["channel"] == "mine"
    assert kwargs["bitrate"] == 1_000_000
    assert kwargs["receive_own_messages"] is False
    assert {f["can_id"] for f in kwargs["can_filters"]} == DRIVE_IDS
    assert resolve_bus_kwargs(cfg.bus, filters=False)["can_filters"] is None


def test_null_interface_and_channel_honour_can_environment(
    no_python_can_config: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    channel = unique_channel()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    cfg = rig_config("bus.interface=null", "bus.channel=null", channel="unused")
    assert cfg.bus.interface is None and cfg.bus.channel is None
    kwargs = resolve_bus_kwargs(cfg.bus)
    assert (kwargs["interface"], kwargs["channel"]) == ("virtual", channel)
    with open_bus(cfg.bus) as bus, can.Bus(interface="virtual", channel=channel) as peer:
        peer.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
        msg = bus.recv(2.0)
        assert msg is not None and msg.arbitration_id == 0x181


def test_null_interface_honours_can_rc_and_config_file(
    no_python_can_config: None, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    cfg = rig_config("bus.interface=null", "bus.channel=null", channel="unused")
    monkeypatch.setattr(can, "rc", {"interface": "virtual", "channel": "from_rc"})
    assert resolve_bus_kwargs(cfg.bus)["channel"] == "from_rc"

    monkeypatch.setattr(can, "rc", {})
    conf = tmp_path / "canrc"
    conf.write_text("[default]\ninterface = virtual\nchannel = from_file\n")
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(conf)])
    kwargs = resolve_bus_kwargs(cfg.bus)
    assert (kwargs["interface"], kwargs["channel"]) == ("virtual", "from_file")


def test_no_interface_anywhere_is_a_bus_error(no_python_can_config: None) -> None:
    cfg = rig_config("bus.interface=null", "bus.channel=null", channel="unused")
    with pytest.raises(BusError, match="no interface") as info:
        open_bus(cfg.bus)
    assert info.value.operation == "open"


def test_unknown_interface_is_a_bus_error_naming_it(no_python_can_config: None) -> None:
    cfg = rig_config("bus.interface=nosuchcan", "bus.channel=can7", channel="unused")
    with pytest.raises(BusError, match="nosuchcan") as info:
        open_bus(cfg.bus)
    assert (info.value.interface, info.value.channel) == ("nosuchcan", "can7")


def af_can_available() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except AttributeError:
        return False
    except OSError as exc:
        if exc.errno == errno.EAFNOSUPPORT:
            return False
        raise
    return True


def test_socketcan_kwargs_are_thin_and_open_fails_typed_without_af_can(
    no_python_can_config: None,
) -> None:
    cfg = rig_config("bus.interface=socketcan", "bus.channel=vcan0", channel="unused")
    kwargs = resolve_bus_kwargs(cfg.bus)
    assert kwargs["interface"] == "socketcan"
    assert kwargs["channel"] == "vcan0"
    assert {f["can_id"] for f in kwargs["can_filters"]} == DRIVE_IDS
    if not af_can_available():
        # These machines: no AF_CAN (errno 97). The factory must say which bus failed.
        with pytest.raises(BusError) as info:
            open_bus(cfg.bus)
        assert (info.value.interface, info.value.channel) == ("socketcan", "vcan0")
        assert "socketcan" in str(info.value) and "vcan0" in str(info.value)
        return
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("AF_CAN available but no vcan0 interface on this host")
    with open_bus(cfg.bus) as bus:
        assert bus.filters is not None


def test_os_error_on_open_is_wrapped(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(**kwargs: object) -> can.BusABC:
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")

    monkeypatch.setattr(can, "Bus", refuse)
    cfg = rig_config("bus.interface=socketcan", channel="chan_x")
    with pytest.raises(BusError, match=r"OSError: .*Address family") as info:
        open_bus(cfg.bus)
    assert (info.value.interface, info.value.channel, info.value.operation) == (
        "socketcan",
        "chan_x",
        "open",
    )


def test_filters_drop_unrelated_traffic_and_shutdown_twice_is_safe() -> None:
    channel = unique_channel()
    cfg = rig_config(channel=channel)
    bus = open_bus(cfg.bus)
    with can.Bus(interface="virtual", channel=channel) as peer:
        for cob_id, extended in (
            (0x185, False),  # TPDO1 of node 5: not ours
            (0x201, False),  # an RPDO: master to drive
            (0x381, False),  # TPDO3: not used
            (0x181, True),  # 29-bit id with the same number
            (0x181, False),  # ours
            (0x704, False),  # ours
        ):
            peer.send(can.Message(arbitration_id=cob_id, data=b"\x00", is_extended_id=extended))
        got = []
        while (msg := bus.recv(0.2)) is not None:
            got.append((msg.arbitration_id, msg.is_extended_id))
    assert got == [(0x181, False), (0x704, False)]
    bus.shutdown()
    bus.shutdown()
    assert channel not in virtual.channels


def test_client_refuses_an_over_budget_bus_with_the_arithmetic() -> None:
    from berthil.config import load_config
    from berthil.driver import DriveClient
    from berthil.errors import BusLoadError

    cfg = load_config(overrides=["bus.control_rate_hz=1000"])
    with pytest.raises(BusLoadError) as ei:
        DriveClient.from_config(cfg)
    msg = str(ei.value)
    assert "98.7%" in msg  # worst case at 1 kHz (drivers/README.md)
    assert "TPDO1 feedback fast" in msg  # the arithmetic, line by line
    assert "bus.accept_overload=true" in msg


def test_client_reports_the_load_it_was_configured_for() -> None:
    from berthil.config import load_config
    from berthil.driver import DriveClient

    ok = DriveClient.from_config(load_config())
    assert ok.bus_load.load_worst == pytest.approx(0.4947, abs=1e-4)
    assert ok.bus_load_warnings == []
    over = DriveClient.from_config(
        load_config(overrides=["bus.control_rate_hz=1000", "bus.accept_overload=true"])
    )
    assert over.bus_load.load_worst > 0.8
    assert any("accepted on request" in w for w in over.bus_load_warnings)
    ok.shutdown()
    over.shutdown()


def test_open_bus_virtual_talks_to_plain_python_can_virtual_buses() -> None:
    """open_bus's cheaper-copy virtual bus is python-can's virtual bus on the wire."""
    from berthil.bus import FastVirtualBus

    channel = unique_channel()
    cfg = rig_config(channel=channel)
    with (
        open_bus(cfg.bus, filters=False) as ours,
        can.Bus(interface="virtual", channel=channel) as plain,
    ):
        assert isinstance(ours, FastVirtualBus)
        sent = can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False)
        ours.send(sent)
        got = plain.recv(1.0)
        assert got is not None
        assert got.equals(sent, timestamp_delta=None, check_channel=False)
        assert got.channel == channel and got.is_rx
        got.data[0] = 0xFF  # each receiver has its own copy
        assert sent.data[0] == 0
        plain.send(can.Message(arbitration_id=0x201, data=b"\x01\x02", is_extended_id=False))
        back = ours.recv(1.0)
        assert back is not None and back.arbitration_id == 0x201 and bytes(back.data) == b"\x01\x02"
        ours.send_frame(0x182, b"\x05\x06\x07")  # the client's and emulator's send path
        framed = plain.recv(1.0)
        assert framed is not None
        assert framed.equals(
            can.Message(arbitration_id=0x182, data=b"\x05\x06\x07", is_extended_id=False),
            timestamp_delta=None,
            check_channel=False,
        )
        assert (framed.channel, framed.is_rx, framed.dlc) == (channel, True, 3)
        assert not (framed.is_remote_frame or framed.is_error_frame or framed.is_fd)


def test_the_raw_lane_between_fast_ends_gives_messages_to_recv_and_frames_to_frame_readers() -> (
    None
):
    """send_frame hands other FastVirtualBus ends one light frame; a python-can reader of such
    an end (recv) still gets a full message, a frame reader the frame, filters apply."""
    from berthil.bus import FastVirtualBus, frame_drain, frame_reader
    from berthil.bus.virtual import FLAG_EXTENDED, FLAG_REMOTE

    channel = unique_channel()
    cfg = rig_config(channel=channel)
    with (
        open_bus(cfg.bus, filters=False) as sender,
        open_bus(cfg.bus, filters=False) as by_recv,
        open_bus(cfg.bus, role="master") as by_frames,  # only what drives send
        can.Bus(interface="virtual", channel=channel) as plain,
    ):
        assert isinstance(by_recv, FastVirtualBus) and isinstance(by_frames, FastVirtualBus)
        read = frame_reader(by_frames)
        payload = bytearray(b"\x01\x02\x03\x04\x05\x06\x07\x08")
        sender.send_frame(0x181, payload)  # a drive's TPDO1: passes the master's filters
        sender.send_frame(0x201, b"\x09")  # an RPDO1: dropped by them
        payload[0] = 0xFF  # the sender's buffer is not what was sent
        msg = by_recv.recv(0.0)
        assert msg is not None
        assert msg.equals(
            can.Message(arbitration_id=0x181, data=bytes(range(1, 9)), is_extended_id=False),
            timestamp_delta=None,
            check_channel=False,
        )
        assert (msg.channel, msg.is_rx, msg.dlc, type(msg.data)) == (channel, True, 8, bytearray)
        assert not (msg.is_remote_frame or msg.is_error_frame or msg.is_fd)
        msg.data[1] = 0xEE  # a reader's message is its own
        second = by_recv.recv(0.0)
        assert second is not None and bytes(second.data) == b"\x09"
        frame = read(0.0)
        assert frame is not None
        t_s, cob_id, data, flags = frame
        assert (cob_id, data, flags) == (0x181, bytes(range(1, 9)), 0)
        assert t_s == msg.timestamp and type(data) is bytes
        assert read(0.0) is None  # the RPDO1 was filtered out
        # the same, everything queued taken at once (what the master's waits do)
        sender.send_frame(0x201, b"\x0a")
        sender.send_frame(0x702, b"\x05")  # a heartbeat: passes
        sender.send_frame(0x080, b"")  # the SYNC: dropped
        assert [(f[1], f[2]) for f in frame_drain(by_frames)()] == [(0x702, b"\x05")]
        assert frame_drain(by_frames)() == []
        while by_recv.recv(0.0) is not None:
            pass
        # python-can's own virtual bus hears the same frames as messages of their own
        heard = [plain.recv(0.0) for _ in range(5)]
        assert [(m.arbitration_id, bytes(m.data)) for m in heard if m] == [
            (0x181, bytes(range(1, 9))),
            (0x201, b"\x09"),
            (0x201, b"\x0a"),
            (0x702, b"\x05"),
            (0x080, b""),
        ]
        # a frame a python-can bus sends comes out of a frame reader with its flags
        plain.send(can.Message(arbitration_id=0x181, is_extended_id=True, data=b""))
        plain.send(can.Message(arbitration_id=0x701, is_remote_frame=True, is_extended_id=False))
        read_all = frame_reader(by_recv)
        got = [read_all(0.0), read_all(0.0)]
        assert [(f[1], f[3]) for f in got if f] == [(0x181, FLAG_EXTENDED), (0x701, FLAG_REMOTE)]


def test_send_frame_reaches_the_receivers_on_the_channel_at_each_send() -> None:
    """Receivers that join or leave between sends get exactly the frames sent meanwhile
    (send_frame keeps its route to the other ends until the channel changes)."""
    from berthil.bus import frame_drain

    channel = unique_channel()
    cfg = rig_config(channel=channel)
    with open_bus(cfg.bus, filters=False) as sender, open_bus(cfg.bus, filters=False) as first:
        take_first = frame_drain(first)
        sender.send_frame(0x181, b"\x01")
        second = open_bus(cfg.bus, filters=False)  # a fast end joins
        take_second = frame_drain(second)
        sender.send_frame(0x182, b"\x02")
        with can.Bus(interface="virtual", channel=channel) as plain:  # python-can's own
            sender.send_frame(0x183, b"\x03")
            heard = plain.recv(0.0)
            assert heard is not None and heard.arbitration_id == 0x183
            assert plain.recv(0.0) is None
        second.shutdown()  # leaves
        sender.send_frame(0x184, b"\x04")
        assert [f[1] for f in take_first()] == [0x181, 0x182, 0x183, 0x184]
        assert [f[1] for f in second.queue._items] == [0x182, 0x183]
        with pytest.raises(can.CanOperationError):
            take_second()
        assert sender.queue._items == deque()  # no receive_own_messages


def test_a_burst_reaches_every_receiver_as_its_frames_sent_one_by_one() -> None:
    """send_frames is send_frame of each frame in order, for each kind of receiver: a fast
    end (one peer and several), python-can's own virtual bus, this bus's own receive queue;
    the frames share one stamp; a closed bus sends nothing."""
    from berthil.bus import FastVirtualBus, FramesNotSent, frame_burst_sender, frame_drain

    cob_ids = (0x201, 0x202, 0x080)
    datas = (b"\x01\x02\x03\x04", bytearray(b"\x05"), b"")
    for kinds in (("fast",), ("fast", "fast"), ("fast", "plain"), ("own",)):
        channel = unique_channel()
        cfg = rig_config(channel=channel)
        sender = open_bus(cfg.bus, filters=False, receive_own_messages="own" in kinds)
        assert isinstance(sender, FastVirtualBus)
        receivers = [
            open_bus(cfg.bus, filters=False)
            if kind == "fast"
            else can.Bus(interface="virtual", channel=channel)
            for kind in kinds
            if kind != "own"
        ]
        try:
            frame_burst_sender(sender)(cob_ids, datas)
            burst = [frame_drain(r)() for r in receivers]
            own_burst = frame_drain(sender)()
            for cob_id, data in zip(cob_ids, datas, strict=True):
                sender.send_frame(cob_id, data)
            single = [frame_drain(r)() for r in receivers]
            own_single = frame_drain(sender)()
            assert [[f[1:] for f in got] for got in burst] == [
                [f[1:] for f in got] for got in single
            ]
            assert [(c, bytes(d), 0) for c, d in zip(cob_ids, datas, strict=True)] == [
                f[1:] for f in (burst[0] if receivers else own_burst)
            ]
            assert [f[1:] for f in own_burst] == [f[1:] for f in own_single]
            assert all(len({f[0] for f in got}) == 1 for got in burst)  # one stamp
            with pytest.raises(ValueError, match="3 COB-IDs for 2 frames"):
                sender.send_frames(cob_ids, datas[:2])
            assert all(frame_drain(r)() == [] for r in receivers)  # nothing went out
        finally:
            for r in receivers:
                r.shutdown()
            sender.shutdown()
        with pytest.raises(FramesNotSent) as info:
            sender.send_frames(cob_ids, datas)
        assert info.value.index == 0 and isinstance(info.value.cause, can.CanOperationError)


def test_a_burst_frame_by_frame_stops_at_the_first_failure_naming_it() -> None:
    """one_by_one (every bus without send_frames): the frames before the failing one went out."""
    from berthil.bus import FramesNotSent, one_by_one

    sent: list[int] = []

    def send(cob_id: int, data: bytes) -> None:
        if cob_id == 0x203:
            raise can.CanOperationError("bus-off (simulated)")
        sent.append(cob_id)

    with pytest.raises(FramesNotSent) as info:
        one_by_one(send)((0x201, 0x202, 0x203, 0x204), (b"", b"", b"", b""))
    assert sent == [0x201, 0x202]
    assert info.value.index == 2 and "bus-off" in str(info.value.cause)
