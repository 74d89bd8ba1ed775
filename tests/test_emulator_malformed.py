"""An emulated drive survives any frame; an emulator that dies anyway says so at once.

Issue 8 gap 1: one SDO request with 0 data bytes used to end the emulator (all four drives)
in lock-step, in real time and through ``can.Bus(interface="berthil")``.
"""

from __future__ import annotations

import time
import uuid

import can
import numpy as np
import pytest

from berthil.config import BerthilConfig, load_config
from berthil.emulator.errors import EmulatorStoppedError
from berthil.emulator.runner import EmulatedArm
from berthil.protocol.ids import COB_ID_SDO_REQUEST_BASE, COB_ID_SDO_RESPONSE_BASE
from berthil.session import EmulatorDeadError, LockstepSession

SDO_UPLOAD_DEVICE_TYPE = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
MALFORMED_SDO: tuple[bytes, ...] = (
    b"",  # no command byte at all
    b"\x40\x00",  # an upload request cut short
    bytes([0x60, 0, 0, 0, 0, 0, 0, 0]),  # segment upload with no transfer open
    bytes([0x00, 0, 0, 0, 0, 0, 0, 0]),  # segment download with no transfer open
    bytes([0xC0, 0x00, 0x10, 0, 0, 0, 0, 0]),  # block download (not supported)
    bytes([0xE0, 0x17, 0x10, 0, 0, 0, 0, 0]),  # no such command specifier
)
REFUSED_WITH_ABORT = 4  # the 8-byte ones above; the short ones are ignored


def config(*overrides: str) -> BerthilConfig:
    return load_config(overrides=[f"bus.channel=mf{uuid.uuid4().hex[:12]}", *overrides])


def send(bus: can.BusABC, cob_id: int, data: bytes) -> None:
    bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))


def frames_until(bus: can.BusABC, cob_ids: set[int], want: int, timeout_s: float = 2.0) -> list:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id in cob_ids:
            got.append(msg)
    return got


def test_lockstep_drives_survive_malformed_sdo_requests_count_them_and_answer_on() -> None:
    with LockstepSession.from_config(config()) as session:
        session.start()
        fb = session.step(np.zeros(4))
        with can.Bus(interface="virtual", channel=session.channel) as intruder:
            for node_id in (1, 2, 3, 4):
                for data in MALFORMED_SDO:
                    send(intruder, COB_ID_SDO_REQUEST_BASE + node_id, data)
            for _ in range(5):
                fb = session.step(np.full(4, 100.0))
            aborts = [
                m
                for m in iter(lambda: intruder.recv(0.0), None)
                if m.arbitration_id in range(0x581, 0x585) and m.data[0] == 0x80
            ]
        assert fb.fresh.all() and fb.ok
        assert session.arm.stats().malformed_frames == 4 * len(MALFORMED_SDO)
        assert len(aborts) == 4 * REFUSED_WITH_ABORT
        assert session.sdo_read(3, 0x1018, 1) == 0x42455254  # the SDO servers still answer


def test_realtime_emulator_thread_survives_an_empty_sdo_request() -> None:
    cfg = config()
    with (
        EmulatedArm(cfg, mode="realtime", auto_operational=True) as arm,
        can.Bus(interface="virtual", channel=cfg.bus.channel) as master,
    ):
        arm.start()
        send(master, COB_ID_SDO_REQUEST_BASE + 1, b"")
        send(master, COB_ID_SDO_REQUEST_BASE + 1, SDO_UPLOAD_DEVICE_TYPE)
        (reply,) = frames_until(master, {COB_ID_SDO_RESPONSE_BASE + 1}, 1)
        assert reply.data[0] == 0x43  # expedited upload response: the server answers
        send(master, 0x080, b"")
        assert len(frames_until(master, set(range(0x181, 0x185)), 4)) == 4
        assert arm.running
        assert arm.stats().malformed_frames == 1


def test_the_plugin_bus_survives_an_empty_sdo_request() -> None:
    with can.Bus(interface="berthil", channel="malformed") as bus:
        send(bus, COB_ID_SDO_REQUEST_BASE + 2, b"")
        send(bus, 0x080, b"")
        assert len(frames_until(bus, set(range(0x181, 0x185)), 4)) == 4
        assert bus.arm is not None and bus.arm.running


def _crash(*_: object, **__: object) -> None:
    raise RuntimeError("emulator bug")


def wait_dead(arm: EmulatedArm) -> None:
    deadline = time.monotonic() + 2.0
    while arm.running and time.monotonic() < deadline:
        time.sleep(0.005)
    assert not arm.running


def test_a_dead_emulator_thread_raises_at_the_next_call_on_the_arm() -> None:
    cfg = config()
    with can.Bus(interface="virtual", channel=cfg.bus.channel) as master:
        arm = EmulatedArm(cfg, mode="realtime").start()
        arm.node.handle_frames = _crash  # type: ignore[method-assign]
        send(master, 0x080, b"")
        wait_dead(arm)
        for call in (arm.readings, arm.truth_now, lambda: arm.status(1), arm.pump, arm.start):
            with pytest.raises(EmulatorStoppedError, match="RuntimeError: emulator bug"):
                call()
        with pytest.raises(EmulatorStoppedError):
            arm.close()
        arm.close()  # closed: safe again


def test_a_dead_plugin_emulator_raises_at_the_next_send_and_recv() -> None:
    bus = can.Bus(interface="berthil", channel="dies")
    try:
        assert bus.arm is not None
        arm = bus.arm
        arm.node.handle_frames = _crash  # type: ignore[method-assign]
        send(bus, 0x080, b"")
        wait_dead(arm)
        with pytest.raises(can.CanOperationError, match="emulated arm stopped"):
            bus.recv(0.0)
        with pytest.raises(can.CanOperationError, match="emulated arm stopped"):
            send(bus, 0x080, b"")
    finally:
        with pytest.raises(EmulatorStoppedError):
            bus.shutdown()


def test_a_dead_lockstep_emulator_raises_at_the_next_step() -> None:
    with LockstepSession.from_config(config()) as session:
        session.start()
        session.arm.node.handle_frames = _crash  # type: ignore[method-assign]
        with pytest.raises(EmulatorDeadError, match="emulator bug"):
            session.step(np.zeros(4))
        with pytest.raises(EmulatorDeadError):
            session.truth()
