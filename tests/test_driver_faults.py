"""Bad input and faults on the virtual bus, asserted on what the drives received."""

from __future__ import annotations

import math
import struct
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from fake_drive import Rig, make_rig

from berthil.bus import one_by_one
from berthil.config import BerthilConfig
from berthil.driver import (
    BusError,
    CommandError,
    DriveFault,
    DriverState,
    FaultReason,
    RejectReason,
    open_bus,
)
from berthil.driver.client import ENABLE_SEQUENCE
from berthil.paths import DRIVERS_DIR
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    ControlBit,
    CounterStatus,
    EmcyCode,
    NmtCommand,
)
from berthil.protocol.crc import e2e_crc8

ENABLE = CONTROL_ENABLE_OPERATION  # the control bits of every command while ENABLED
RUN = ENABLE
ZERO_OFF = (0, 0)
ALL = (1, 2, 3, 4)


def faults_of(rig: Rig, reason: FaultReason) -> list[DriveFault]:
    return [f for f in rig.client.faults if isinstance(f, DriveFault) and f.reason is reason]


def assert_only_rejects(rig: Rig, node_id: int, **expected: int) -> None:
    drive = rig.client.health().drives[rig.client.node_ids.index(node_id)]
    want = {r.value: expected.get(r.value, 0) for r in RejectReason}
    assert dict(drive.rejected) == want


# ------------------------------------------------------------------ commands


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_or_inf_raises_and_commands_zero_instead(bad: float) -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 500.0))
        rig.begin()
        mark = rig.mark()
        with pytest.raises(CommandError) as info:
            rig.client.send_commands(np.array([100.0, bad, 200.0, 300.0]))
        assert info.value.node_ids == (2,)
        assert "node(s) 2" in str(info.value) and "0 mA sent" in str(info.value)
        assert rig.commands_since(mark) == {n: [(0, ENABLE)] for n in ALL}
        assert rig.client.health().refused_commands == 1
        assert rig.client.state is DriverState.ENABLED
        _, report = rig.cycle(np.array([100.0, 150.0, 200.0, 300.0]))
        assert report.applied
        assert rig.commands_since(mark)[2][-1] == (150, ENABLE)


def test_wrong_shape_raises_and_commands_zero() -> None:
    with make_rig() as rig:
        rig.begin()
        mark = rig.mark()
        with pytest.raises(CommandError, match=r"shape \(4,\)"):
            rig.client.send_commands(np.zeros(3))
        assert rig.commands_since(mark) == {n: [(0, ENABLE)] for n in ALL}


class _Amps:
    """An object with ``__float__``: numpy would turn it into a number."""

    def __float__(self) -> float:
        return 1200.0


BAD_COMMANDS: dict[str, object] = {
    "numeric-string": ["1500", 0.0, 0.0, 0.0],
    "numeric-string-array": np.array(["1500", "0", "0", "0"]),
    "string": ["abc", 0.0, 0.0, 0.0],
    "bare-string": "1500",
    "complex": [1 + 2j, 0.0, 0.0, 0.0],
    "complex-array": np.array([1200j, 0, 0, 0]),
    "dict": {0: 1200.0, 1: 0.0, 2: 0.0, 3: 0.0},
    "ragged": [[1200.0, 0.0], 0.0, 0.0, 0.0],
    "bools": [True, False, False, False],
    "bool-array": np.ones(4, dtype=bool),
    "object": [_Amps(), 0.0, 0.0, 0.0],
    "object-array": np.array([1200.0, 0, 0, 0], dtype=object),
    "huge-int": [10**400, 0, 0, 0],
    "none": None,
    "column": np.zeros((4, 1)),
    "short-list": [1200.0, 0.0, 0.0],
}


def test_anything_but_a_finite_real_array_is_a_command_error_and_0_ma() -> None:
    with make_rig() as rig:
        for refused, (name, bad) in enumerate(BAD_COMMANDS.items(), start=1):
            rig.cycle(np.full(4, 1200.0))
            rig.begin()
            mark = rig.mark()
            with pytest.raises(CommandError, match="0 mA sent to every drive"):
                rig.client.send_commands(bad)  # type: ignore[arg-type]
            assert rig.commands_since(mark) == {n: [(0, RUN)] for n in ALL}, name
            assert rig.client.health().refused_commands == refused, name
            assert rig.client.state is DriverState.ENABLED, name


@pytest.mark.parametrize(
    "good",
    [
        pytest.param([100, 200.0, np.int16(300), np.float32(400.0)], id="mixed-list"),
        pytest.param((100, 200, 300, 400), id="int-tuple"),
        pytest.param(np.array([100, 200, 300, 400], dtype=np.uint16), id="uint16-array"),
    ],
)
def test_real_numbers_in_lists_tuples_and_integer_arrays_are_commands(good: object) -> None:
    with make_rig() as rig:
        rig.begin()
        mark = rig.mark()
        report = rig.client.send_commands(good)  # type: ignore[arg-type]
        assert report.applied and report.current_ma.tolist() == [100, 200, 300, 400]
        assert rig.commands_since(mark) == {n: [(100 * n, RUN)] for n in ALL}


def limited_params(tmp_path: Path, joint_index: int, limit_ma: int) -> Path:
    text = (DRIVERS_DIR / "drive_params.yaml").read_text()
    parts = text.split("current_limit_ma: 3000")
    assert len(parts) == 5
    parts[joint_index] += f"current_limit_ma: {limit_ma}"
    out = ""
    for k, part in enumerate(parts[:-1]):
        out += part + ("" if k == joint_index else "current_limit_ma: 3000")
    path = tmp_path / "drive_params.yaml"
    path.write_text(out + parts[-1])
    return path


def test_out_of_range_commands_are_clamped_to_each_drive_limit_and_flagged(
    tmp_path: Path,
) -> None:
    params = limited_params(tmp_path, joint_index=1, limit_ma=1500)
    with make_rig(f"drives.params_path={params}") as rig:
        assert rig.fake.node(2).writes[(0x2202, 0)] == 1500  # written at bring-up
        np.testing.assert_array_equal(rig.client.current_limit_ma, [3000, 1500, 3000, 3000])
        mark = rig.mark()
        _, report = rig.cycle(np.array([5000.0, -4000.0, 2999.6, -3000.0]))
        np.testing.assert_array_equal(report.current_ma, [3000, -1500, 3000, -3000])
        np.testing.assert_array_equal(report.clamped, [True, True, False, False])
        assert report.applied
        wire = rig.commands_since(mark)
        assert [wire[n] for n in ALL] == [
            [(3000, ENABLE)],
            [(-1500, ENABLE)],
            [(3000, ENABLE)],
            [(-3000, ENABLE)],
        ]
        assert rig.client.health().clamped_commands == 2
        # within the other drives' limits, over this one's: clamped here only
        _, report = rig.cycle(np.array([2000.0, 1600.0, -2000.0, 100.0]))
        np.testing.assert_array_equal(report.current_ma, [2000, 1500, -2000, 100])
        assert report.clamped.tolist() == [False, True, False, False]
        # within every limit: rounded half to even, nothing flagged
        _, report = rig.cycle(np.array([0.5, 1499.5, -2.5, -1.5]))
        np.testing.assert_array_equal(report.current_ma, [0, 1500, -2, -2])
        assert not report.clamped.any()
        assert rig.client.health().clamped_commands == 3
        # an integer array is clamped and rounded as its floats (huge values too)
        _, report = rig.cycle(np.array([2**62, -(2**62), 1, -1], dtype=np.int64))
        np.testing.assert_array_equal(report.current_ma, [3000, -1500, 1, -1])
        assert report.clamped.tolist() == [True, True, False, False]
        # finite values whose sum overflows are commands (clamped), not refused
        _, report = rig.cycle(np.array([1e308, 1e308, -1e308, 0.0]))
        np.testing.assert_array_equal(report.current_ma, [3000, 1500, -3000, 0])
        assert report.applied and report.clamped.tolist() == [True, True, True, False]
        every_current = [c.current_ma for n in ALL for c in rig.fake.commands(n)]
        assert max(abs(c) for c in every_current) <= 3000


def test_a_drive_parameter_above_the_3000_ma_cap_is_written_and_commanded_as_3000(
    tmp_path: Path,
) -> None:
    params = limited_params(tmp_path, joint_index=2, limit_ma=5000)
    with make_rig(f"drives.params_path={params}") as rig:
        assert rig.fake.node(3).writes[(0x2202, 0)] == 3000  # the paper's ±3000 mA cap
        np.testing.assert_array_equal(rig.client.current_limit_ma, [3000, 3000, 3000, 3000])
        mark = rig.mark()
        _, report = rig.cycle(np.array([100.0, 200.0, 4000.0, -300.0]))
        np.testing.assert_array_equal(report.current_ma, [100, 200, 3000, -300])
        np.testing.assert_array_equal(report.clamped, [False, False, True, False])
        _, report = rig.cycle(np.array([0.0, 0.0, -5000.0, 0.0]))
        np.testing.assert_array_equal(report.current_ma, [0, 0, -3000, 0])
        assert report.clamped.tolist() == [False, False, True, False]
        assert [c for c, _ in rig.commands_since(mark)[3]] == [3000, -3000]
        assert rig.client.health().clamped_commands == 2


# ------------------------------------------------------------------ received frames


@pytest.mark.parametrize(
    ("tamper", "reason", "after_loss"),
    [
        ("crc", RejectReason.BAD_CRC, 1),
        ("length", RejectReason.WRONG_LENGTH, 1),
        ("repeat", RejectReason.REPEATED_COUNTER, 0),
        ("skip", RejectReason.SKIPPED_COUNTER, 0),  # the next frame continues it: a re-sync
    ],
)
def test_bad_tpdo1_is_rejected_counted_and_held(
    tamper: str, reason: RejectReason, after_loss: int
) -> None:
    with make_rig() as rig:
        rig.fake.set(2, position_counts=100)
        fb, _ = rig.cycle()
        q_before = fb.q_rad[1]
        rig.fake.set(2, position_counts=150, tamper=deque([tamper]))
        fb, _ = rig.cycle()
        assert fb.degraded and not fb.fresh[1] and fb.fresh[[0, 2, 3]].all()
        assert fb.q_rad[1] == q_before  # held, the bad frame never reached the state
        assert_only_rejects(rig, 2, **{reason.value: 1})
        assert rig.client.state is DriverState.ENABLED
        fb, _ = rig.cycle()
        assert fb.fresh.all()
        assert fb.q_rad[1] == pytest.approx(150 * 2 * math.pi / 131072)
        health = rig.client.health()
        assert health.drives[1].accepted_after_loss == after_loss
        assert health.drives[1].resyncs == (tamper == "skip")
        assert_only_rejects(rig, 2, **{reason.value: 1})
        for node_id in (1, 3, 4):
            assert_only_rejects(rig, node_id)


def test_frame_lost_on_the_bus_is_held_then_the_counter_gap_is_accepted() -> None:
    with make_rig() as rig:
        rig.cycle()
        rig.fake.set(3, tamper=deque(["drop"]))
        fb, _ = rig.cycle()
        assert fb.degraded and not fb.fresh[2]
        fb, _ = rig.cycle()
        assert fb.fresh.all()
        assert rig.client.health().drives[2].accepted_after_loss == 1
        assert_only_rejects(rig, 3)


def test_bad_heartbeat_emcy_and_tpdo2_frames_are_rejected_by_reason() -> None:
    with make_rig() as rig:
        rig.cycle()
        fake = rig.fake
        fake.inject(0x702, b"\x33")  # heartbeat with no NMT state
        fake.inject(0x702, b"\x05\x00")  # heartbeat of 2 bytes
        fake.inject(0x082, bytes(7))  # EMCY of 7 bytes
        payload = struct.pack("<hHB", 0, 0, 0x13)  # reserved bits 36..39 set
        fake.inject(0x282, payload + bytes([e2e_crc8(0x282, payload)]))
        fake.inject(0x282, payload + bytes([e2e_crc8(0x282, payload) ^ 1]))
        fb, _ = rig.cycle()
        assert_only_rejects(rig, 2, malformed=2, wrong_length=2, bad_crc=1)
        assert fb.fresh.all() and not fb.faults
        assert rig.client.state is DriverState.ENABLED
        assert rig.client.health().drives[1].emergencies == 0


def unfiltered(cfg: BerthilConfig) -> can.BusABC:
    return open_bus(cfg.bus, filters=False)


def inject_foreign_frames(rig: Rig) -> None:
    rig.fake.inject(0x185, bytes(8))  # TPDO1 of node 5, not on our arm
    rig.fake.inject(0x381, bytes(8))  # TPDO3 of node 1: not in the protocol
    rig.fake.inject(0x181, bytes(8), extended=True)  # 29-bit id
    rig.fake.inject(0x181, b"", remote=True)  # remote request
    rig.fake.inject(0x000, b"\x01\x05")  # another master starting node 5


def test_unknown_ids_are_counted_without_filters_and_never_reach_the_state() -> None:
    with make_rig(client_bus=unfiltered) as rig:
        fb0, _ = rig.cycle()
        inject_foreign_frames(rig)
        fb, _ = rig.cycle()
        health = rig.client.health()
        assert health.unknown_id == 5
        assert health.rejected(RejectReason.UNKNOWN_ID) == 5
        assert fb.fresh.all() and not fb.degraded
        np.testing.assert_array_equal(fb.q_rad, fb0.q_rad)
        for node_id in ALL:
            assert_only_rejects(rig, node_id)


def test_unknown_ids_are_dropped_by_the_bus_filters() -> None:
    with make_rig() as rig:
        rig.cycle()
        inject_foreign_frames(rig)
        fb, _ = rig.cycle()
        # Only the remote request passes: python-can filters match the id, not the RTR bit.
        assert rig.client.health().unknown_id == 1
        assert fb.fresh.all()


# ------------------------------------------------------------------ faults


def test_one_missing_cycle_is_held_and_degraded_but_no_fault() -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 200.0))
        rig.fake.set(3, silent_syncs=1)
        fb, report = rig.cycle(np.full(4, 200.0))
        assert fb.degraded and fb.held.tolist() == [False, False, True, False]
        assert report.applied and rig.client.state is DriverState.ENABLED
        fb, _ = rig.cycle(np.full(4, 200.0))
        assert not fb.degraded


def test_feedback_lost_beyond_max_missed_cycles_stops_the_arm_until_reenabled() -> None:
    with make_rig("driver.max_missed_cycles=3") as rig:
        rig.cycle(np.full(4, 500.0))
        rig.fake.set(3, silent=True)
        for _ in range(3):
            fb, report = rig.cycle(np.full(4, 500.0))
            assert fb.degraded and report.applied
        mark = rig.mark()
        fb = rig.begin()
        assert rig.client.state is DriverState.FAULT and fb.state is DriverState.FAULT
        (fault,) = faults_of(rig, FaultReason.FEEDBACK_LOST)
        assert fault.node_id == 3 and "4 consecutive cycles" in str(fault)
        assert fb.faults == (fault,) and fb.drive_fault.tolist() == [False, False, True, False]
        # collect() itself stopped the arm, before the controller sent anything
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}
        report = rig.client.send_commands(np.full(4, 500.0))
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}  # still one frame each

        mark = rig.mark()
        _, report = rig.cycle(np.full(4, 500.0))  # stays stopped
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}

        rig.fake.set(3, silent=False)
        mark = rig.mark()
        rig.client.reenable()
        assert rig.client.state is DriverState.ENABLED and not rig.client.faults
        wire = rig.commands_since(mark)
        for n in ALL:  # fault reset, then the enable sequence
            assert wire[n][0] == (0, int(ControlBit.FAULT_RESET))
            assert wire[n][1:] == [(0, c) for c in ENABLE_SEQUENCE[:3]]
        mark = rig.mark()
        _, report = rig.cycle(np.full(4, 500.0))
        assert report.applied
        assert rig.commands_since(mark) == {n: [(500, ENABLE)] for n in ALL}


def test_heartbeat_lost_stops_the_arm_and_reenable_brings_the_drives_up_again() -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 300.0))
        rig.fake.set(4, mute_heartbeat=True)
        rig.cycle(np.full(4, 300.0))  # everything sent before the mute is now in
        rig.manual_clock.advance(0.3)  # > heartbeat_consumer_time_ms = 250
        mark = rig.mark()
        _, report = rig.cycle(np.full(4, 300.0))
        assert rig.client.state is DriverState.FAULT
        (lost,) = faults_of(rig, FaultReason.HEARTBEAT_LOST)
        assert lost.node_id == 4 and "consumer time 250 ms" in str(lost)
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}

        rig.fake.set(4, mute_heartbeat=False)
        rig.client.reenable()
        assert rig.client.state is DriverState.ENABLED
        assert rig.fake.node(4).nmt_log.count(NmtCommand.RESET_COMMUNICATION) == 2
        _, report = rig.cycle(np.full(4, 300.0))
        assert report.applied


def test_emcy_puts_that_drive_in_fault_and_stops_the_arm() -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 800.0))
        mark = rig.mark()
        rig.fake.emergency(2, EmcyCode.CONTINUOUS_OVER_CURRENT)
        fb, report = rig.cycle(np.full(4, 800.0))
        assert rig.client.state is DriverState.FAULT
        (emcy,) = faults_of(rig, FaultReason.EMERGENCY)
        assert emcy.node_id == 2 and emcy.error_code == 0x2310
        assert "CONTINUOUS_OVER_CURRENT" in str(emcy)
        assert fb.drive_fault.tolist() == [False, True, False, False]
        assert {f.node_id for f in rig.client.faults if isinstance(f, DriveFault)} == {2}
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}
        health = rig.client.health().drives[1]
        assert (health.emergencies, health.last_emcy_code) == (1, 0x2310)

        rig.client.reenable()  # fault reset clears the drive's latched fault
        assert rig.client.state is DriverState.ENABLED
        assert not rig.fake.node(2).fault


def test_fault_bit_in_tpdo1_without_emcy_stops_the_arm() -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 800.0))
        rig.fake.set(3, fault=True)  # the status bit alone, no EMCY
        mark = rig.mark()
        fb, report = rig.cycle(np.full(4, 800.0))
        assert rig.client.state is DriverState.FAULT
        (fault,) = faults_of(rig, FaultReason.DRIVE_FAULT)
        assert fault.node_id == 3 and not faults_of(rig, FaultReason.EMERGENCY)
        assert fb.drive_fault.tolist() == [False, False, True, False]
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}


@pytest.mark.parametrize("watchdog", [False, True])
def test_a_drive_dropping_operation_enabled_while_enabled_stops_the_arm(watchdog: bool) -> None:
    with make_rig() as rig:
        rig.cycle(np.full(4, 800.0))
        rig.fake.set(1, enabled=False, watchdog_expired=watchdog, ignore_enable=True)
        mark = rig.mark()
        _, report = rig.cycle(np.full(4, 800.0))
        assert rig.client.state is DriverState.FAULT
        (fault,) = faults_of(rig, FaultReason.DISABLED)
        assert fault.node_id == 1
        assert ("command watchdog expired" in str(fault)) is watchdog
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}


class FlakyBus:
    """Wraps the client's virtual bus: send (or receive) raises like a bus-off adapter."""

    def __init__(self) -> None:
        self.bus: can.BusABC | None = None
        self.fail_send_id: int | None = None
        self.fail_all_sends = False
        self.fail_recv = False
        self.fail_recv_when: Callable[[], bool] | None = None
        """Fail the first drain of what is queued for which this holds."""
        self.recv_failed = threading.Event()

    def open(self, cfg: BerthilConfig) -> can.BusABC:
        bus: Any = open_bus(cfg.bus)
        send_frame, recv_frame, recv_frames = bus.send_frame, bus.recv_frame, bus.recv_frames

        def flaky_send_frame(cob_id: int, data: bytes) -> None:
            if self.fail_all_sends or cob_id == self.fail_send_id:
                self.fail_send_id = None
                raise can.CanOperationError("Failed to transmit: bus-off (simulated)")
            send_frame(cob_id, data)

        def flaky_recv_frame(timeout: float | None = None) -> Any:
            if self.fail_recv:
                self.fail_recv = False
                self.recv_failed.set()
                raise can.CanOperationError("Error receiving: bus-off (simulated)")
            return recv_frame(timeout)

        def flaky_recv_frames() -> Any:
            if self.fail_recv or (self.fail_recv_when is not None and self.fail_recv_when()):
                self.fail_recv = False
                self.fail_recv_when = None
                self.recv_failed.set()
                raise can.CanOperationError("Error receiving: bus-off (simulated)")
            return recv_frames()

        bus.send_frame = flaky_send_frame  # what the client sends with (bus.frame_sender)
        bus.send_frames = one_by_one(flaky_send_frame)  # its bursts (bus.frame_burst_sender)
        bus.recv_frame = flaky_recv_frame  # what it receives with (bus.frame_reader,
        bus.recv_frames = flaky_recv_frames  # bus.frame_drain)
        self.bus = bus
        return bus


def test_send_failure_is_a_bus_error_naming_the_channel_and_stops_the_arm() -> None:
    flaky = FlakyBus()
    with make_rig(client_bus=flaky.open) as rig:
        rig.cycle(np.full(4, 100.0))
        rig.begin()
        mark = rig.mark()
        flaky.fail_send_id = 0x202
        with pytest.raises(BusError) as info:
            rig.client.send_commands(np.full(4, 100.0))
        err = info.value
        assert (err.interface, err.channel, err.operation, err.frame_id) == (
            "virtual",
            rig.channel,
            "send",
            0x202,
        )
        assert rig.channel in str(err) and "bus-off" in str(err)
        assert rig.client.state is DriverState.FAULT and rig.client.faults == (err,)
        wire = rig.commands_since(mark)
        assert wire[1] == [(100, ENABLE), ZERO_OFF]  # node 1 got its command, then the stop
        assert all(wire[n] == [ZERO_OFF] for n in (2, 3, 4))
        # the failed frame did not use up node 2's alive counter: the stop is in sequence
        assert rig.fake.node(2).command_verdicts[-1] == CounterStatus.OK
        mark = rig.mark()
        _, report = rig.cycle(np.full(4, 100.0))
        assert not report.applied
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}
        rig.client.reenable()  # bus errors: full bring-up again
        assert rig.client.state is DriverState.ENABLED


def test_bus_off_on_every_send_faults_and_shutdown_still_releases_the_bus() -> None:
    flaky = FlakyBus()
    with make_rig(client_bus=flaky.open) as rig:
        rig.cycle()
        flaky.fail_all_sends = True
        with pytest.raises(BusError) as info:
            rig.begin()
        assert info.value.frame_id == 0x080 and info.value.operation == "send"
        assert rig.client.state is DriverState.FAULT
        assert rig.client.health().bus_errors == 5  # SYNC + 4 stop commands that failed
        rig.client.shutdown()
        assert rig.client.state is DriverState.CLOSED


def test_receive_failure_is_a_bus_error_at_the_next_collect_and_stops_the_arm() -> None:
    flaky = FlakyBus()
    with make_rig(client_bus=flaky.open) as rig:
        rig.cycle()
        flaky.fail_recv = True  # the client's next read of the bus (before the SYNC) fails
        rig.manual_clock.advance(rig.client.cycle_period_s)
        rig.client.sync()
        assert flaky.recv_failed.is_set()
        mark = rig.mark()
        with pytest.raises(BusError) as info:
            rig.client.collect()
        assert info.value.operation == "receive" and info.value.channel == rig.channel
        assert rig.client.state is DriverState.FAULT
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}
        rig.client.reenable()
        assert rig.client.state is DriverState.ENABLED


def test_receive_failure_while_collecting_is_a_bus_error_and_stops_the_arm() -> None:
    flaky = FlakyBus()
    with make_rig(client_bus=flaky.open) as rig:
        rig.cycle()
        rig.manual_clock.advance(rig.client.cycle_period_s)
        rig.client.sync()
        flaky.fail_recv = True  # fails inside collect's read of the cycle's frames
        mark = rig.mark()
        with pytest.raises(BusError) as info:
            rig.client.collect()
        assert info.value.operation == "receive"
        assert rig.client.state is DriverState.FAULT
        assert rig.commands_since(mark) == {n: [ZERO_OFF] for n in ALL}
        fb, report = rig.cycle(np.full(4, 300.0))  # latched until reenable
        assert fb.state is DriverState.FAULT and fb.faults == (info.value,)
        assert not report.applied


def test_receive_failure_after_the_cycles_feedback_is_in_is_a_bus_error_too() -> None:
    flaky = FlakyBus()
    with make_rig(client_bus=flaky.open) as rig:
        rig.cycle()
        rig.manual_clock.advance(rig.client.cycle_period_s)
        rig.client.sync()
        flaky.fail_recv_when = rig.client._rx.cycle_complete  # the read after the wait
        with pytest.raises(BusError) as info:
            rig.client.collect()
        assert flaky.recv_failed.is_set()
        assert info.value.operation == "receive"
        assert rig.client.state is DriverState.FAULT


# ------------------------------------------------------------------ the healthy-cycle shortcut


def _faulty_run(shortcut: bool) -> tuple[list[object], set[FaultReason]]:
    """A lock-step run through every fault judge_cycle knows, reenabling after each;
    every cycle's feedback, the health counters and every frame."""
    from berthil.config import load_config
    from berthil.session import LockstepSession

    cfg = load_config(overrides=["bus.channel=shortcut" + str(shortcut), "emulator.seed=2"])
    out: list[object] = []
    reasons: set[FaultReason] = set()
    with LockstepSession.from_config(cfg) as session:
        session.add_frame_tap(lambda t, cob_id, data, rx: out.append((t, cob_id, data, rx)))
        session.client._judge_shortcut = shortcut
        fb = session.start()
        faults, t0 = session.arm.faults, session.time_s
        faults.drop(["tpdo1"], node_ids=[3], start_s=t0 + 0.1, duration_s=0.012)  # lost
        emcy = struct.pack("<HB5x", EmcyCode.CAN_OVERRUN, 0x11)  # an EMCY, nothing else
        faults.babble(0x082, duration_s=0.01, max_frames=1, start_s=t0 + 0.4, data=emcy)
        faults.drop(["tpdo2"], start_s=t0 + 0.6, duration_s=0.4)  # slow feedback lost
        faults.heartbeat_loss(2, start_s=t0 + 1.2, duration_s=0.5)  # heartbeat lost
        # bits flipped under a valid CRC: a fault bit, an "operation enabled" off, alone
        faults.corrupt(["tpdo1"], node_ids=[1], start_s=t0 + 2.0, duration_s=0.7, keep_crc=True)
        faults.drive_fault(4, start_s=t0 + 3.0)  # EMCY and fault bit
        faults.power_cycle(3, start_s=t0 + 3.6)  # NMT state
        for k in range(1900):
            fb = session.step(300.0 * np.sin(0.01 * k + np.arange(4)))
            reasons |= {f.reason for f in fb.faults if isinstance(f, DriveFault)}
            out.append((repr(fb), fb.fresh.tolist(), fb.age_s.tolist(), fb.q_rad.tolist()))
            if fb.state is DriverState.FAULT and k % 50 == 0:
                try:
                    fb = session.reenable()
                except DriveFault as exc:  # a fault again in the enable sequence
                    reasons.add(exc.reason)
                    out.append(repr(exc))
                else:
                    out.append(repr(fb))
        out.append(repr(session.health()))
    return out, reasons


def test_the_healthy_cycle_shortcut_gives_what_judging_every_cycle_gives() -> None:
    with_shortcut, reasons = _faulty_run(True)
    judged, _ = _faulty_run(False)
    assert reasons >= {
        FaultReason.FEEDBACK_LOST,
        FaultReason.SLOW_FEEDBACK_LOST,
        FaultReason.HEARTBEAT_LOST,
        FaultReason.DRIVE_FAULT,
        FaultReason.EMERGENCY,
        FaultReason.DISABLED,
        FaultReason.NMT_STATE,
    }
    assert with_shortcut == judged
