"""The python-can interface ``berthil``: ``can.Bus(interface="berthil", ...)`` alone gives
a bus with an emulated arm that answers SYNC."""

from __future__ import annotations

import subprocess
import sys
import time
from importlib.metadata import entry_points

import can
import can.interfaces.virtual
import pytest

from berthil.emulator.plugin import BerthilBus
from berthil.errors import ConfigError
from berthil.protocol.codec import NmtCommand, StatusBit, decode_feedback_fast, encode_nmt


def collect(
    bus: can.BusABC, want: int, cob_ids: range, timeout_s: float = 2.0
) -> list[can.Message]:
    """Frames with an id in ``cob_ids`` until ``want`` of them arrived (other frames skipped)."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id in cob_ids:
            got.append(msg)
    return got


def sync(bus: can.BusABC) -> None:
    bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))


def test_the_entry_point_is_registered() -> None:
    (ep,) = [e for e in entry_points(group="can.interface") if e.name == "berthil"]
    assert ep.value == "berthil.emulator.plugin:BerthilBus"
    assert ep.load() is BerthilBus
    assert "berthil" in can.interfaces.VALID_INTERFACES


def test_a_bare_can_bus_answers_sync_with_four_decodable_tpdo1() -> None:
    bus = can.Bus(interface="berthil", channel="x")
    try:
        assert isinstance(bus, BerthilBus)
        assert "emulated BERT II arm 'x' (realtime" in bus.channel_info
        boot = collect(bus, 4, range(0x701, 0x705))
        assert sorted(m.arbitration_id for m in boot) == [0x701, 0x702, 0x703, 0x704]
        assert {bytes(m.data) for m in boot} == {b"\x00"}
        sync(bus)
        answer = collect(bus, 4, range(0x181, 0x185))
        assert sorted(m.arbitration_id for m in answer) == [0x181, 0x182, 0x183, 0x184]
        readings = bus.arm.readings() if bus.arm is not None else None
        assert readings is not None
        for m in answer:
            fb = decode_feedback_fast(m.arbitration_id - 0x180, m.data)
            assert fb.status == 0 and fb.alive == 0
            assert abs(fb.position_counts) <= 1 << 16  # within ±180°
        assert not (StatusBit.FAULT & decode_feedback_fast(1, answer[0].data).status)
    finally:
        bus.shutdown()
    bus.shutdown()  # safe twice
    assert bus.arm is None


def test_kwargs_select_the_mode_overrides_and_nmt_behaviour() -> None:
    with can.Bus(
        interface="berthil",
        channel="arm2",
        mode="lockstep",
        auto_operational="false",
        overrides="bus.control_rate_hz=1000;bus.accept_overload=true",
        can_filters=[{"can_id": 0x180, "can_mask": 0x780, "extended": False}],  # TPDO1 only
    ) as bus:
        assert "(lockstep" in bus.channel_info and "1000 Hz" in bus.channel_info
        sync(bus)
        assert collect(bus, 1, range(0x000, 0x800), timeout_s=0.3) == []  # pre-operational
        bus.send(
            can.Message(arbitration_id=0, data=encode_nmt(NmtCommand.START), is_extended_id=False)
        )
        sync(bus)
        answer = collect(bus, 4, range(0x000, 0x800))
        assert sorted(m.arbitration_id for m in answer) == [0x181, 0x182, 0x183, 0x184]
        assert isinstance(bus, BerthilBus) and bus.arm is not None
        assert bus.arm.simulation.time_s == pytest.approx(0.002)  # 2 SYNCs at 1 kHz


def test_a_bad_config_is_a_can_initialization_error_caused_by_the_config() -> None:
    with pytest.raises(can.CanInitializationError) as err:
        can.Bus(interface="berthil", channel="x", overrides=["bus.control_rate_hz=-1"])
    assert isinstance(err.value.__cause__, ConfigError)
    with pytest.raises(can.CanInitializationError, match="mode"):
        can.Bus(interface="berthil", channel="x", mode="warp")


def test_the_plugin_works_from_a_fresh_interpreter() -> None:
    code = (
        "import can\n"
        "bus = can.Bus(interface='berthil', channel='fresh')\n"
        "bus.send(can.Message(arbitration_id=0x80, data=b'', is_extended_id=False))\n"
        "ids = set()\n"
        "for _ in range(200):\n"
        "    m = bus.recv(0.05)\n"
        "    if m is not None and 0x181 <= m.arbitration_id <= 0x184:\n"
        "        ids.add(m.arbitration_id)\n"
        "    if len(ids) == 4:\n"
        "        break\n"
        "bus.shutdown()\n"
        "print(sorted(ids))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[385, 386, 387, 388]"
