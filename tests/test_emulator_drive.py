"""One emulated drive without a bus: exact RX/TX byte scripts, state machine, timers, limits.

Everything here calls :class:`berthil.emulator.drive.EmulatedDrive` directly with the
drive's time as an argument, as canopen's SDO tests replay a byte script without a bus.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from berthil.emulator.drive import DriveSdoParams, EmulatedDrive, powers_into
from berthil.errors import ProtocolError
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    CONTROL_SHUTDOWN,
    CONTROL_SWITCH_ON,
    ControlBit,
    EmcyCode,
    NmtCommand,
    NmtState,
    RejectReason,
    StatusBit,
    Statusword,
    decode_emcy,
    decode_feedback_fast,
    decode_feedback_slow,
    encode_command,
    encode_feedback_fast,
)
from berthil.protocol.crc import e2e_crc8

NODE = 3
ENABLE = CONTROL_ENABLE_OPERATION  # switch on + enable operation: keeps a drive enabled
SWITCH_ON = CONTROL_SWITCH_ON
SHUTDOWN = CONTROL_SHUTDOWN
QUICK = int(ControlBit.QUICK_STOP)
RESET = int(ControlBit.FAULT_RESET)
PERIOD_S = 0.001
READING = (1234, -56, 789, 0, False)  # position, velocity, bridge, applied current, saturated


def defaults(**changes: int) -> DriveSdoParams:
    values = {
        "heartbeat_producer_time_ms": 100,
        "tpdo2_transmission_type": 50,
        "command_watchdog_time_ms": 20,
        "current_limit_ma": 3000,
    }
    values.update(changes)
    return DriveSdoParams(**values)


class Master:
    """Builds valid RPDO1 bytes with a running alive counter."""

    def __init__(self, node_id: int = NODE) -> None:
        self.node_id = node_id
        self.alive = 0

    def cmd(self, current_ma: int, control: int) -> bytes:
        data = encode_command(self.node_id, current_ma, control, self.alive)
        self.alive = (self.alive + 1) & 0xF
        return data


def started(**changes: int) -> tuple[EmulatedDrive, Master]:
    drive = EmulatedDrive(NODE, defaults(**changes))
    drive.power_on(0.0)
    drive.on_nmt(NmtCommand.START, 0.0)
    return drive, Master()


def enable(drive: EmulatedDrive, master: Master, now_s: float = 0.0) -> None:
    """The enable sequence: shutdown, switch on, enable operation (0 mA)."""
    for control in (SHUTDOWN, SWITCH_ON, ENABLE):
        assert drive.on_command(master.cmd(0, control), now_s) == []
    assert drive.operation_enabled


def enabled(**changes: int) -> tuple[EmulatedDrive, Master]:
    drive, master = started(**changes)
    enable(drive, master)
    return drive, master


def emcy_codes(frames: list[tuple[int, bytes]]) -> list[int]:
    return [decode_emcy(NODE, d).error_code for c, d in frames if c == 0x080 + NODE]


# --------------------------------------------------------------------------- byte scripts


def test_byte_script_boot_start_sync_enable() -> None:
    drive = EmulatedDrive(NODE, defaults())
    assert drive.power_on(0.0) == [(0x703, b"\x00")]  # boot-up heartbeat
    assert drive.nmt_state is NmtState.PRE_OPERATIONAL
    assert drive.on_sync(*READING) == []  # no PDO before NMT start
    assert drive.on_nmt(NmtCommand.START, 0.0) == []
    # first SYNC: TPDO1, alive counter 0, status 0
    assert drive.on_sync(*READING) == [(0x183, encode_feedback_fast(3, 1234, -56, 789, 0, 0))]
    # shutdown, switch on, then enable operation with 1500 mA
    assert drive.on_command(encode_command(3, 0, SHUTDOWN, 0), 0.001) == []
    assert drive.statusword == Statusword.READY_TO_SWITCH_ON
    assert drive.on_command(encode_command(3, 0, SWITCH_ON, 1), 0.001) == []
    assert drive.statusword == Statusword.READY_TO_SWITCH_ON | Statusword.SWITCHED_ON
    assert drive.power() == (0, False)
    cmd = encode_command(3, 1500, ENABLE, 2)
    assert drive.on_command(cmd, 0.001) == []
    assert drive.power() == (1500, True)
    frames = drive.on_sync(1235, -56, 789, 1500, False)
    assert frames == [
        (0x183, encode_feedback_fast(3, 1235, -56, 789, StatusBit.OPERATION_ENABLED, 1))
    ]


def test_worked_example_of_the_readme_is_accepted() -> None:
    drive = EmulatedDrive(1, defaults())
    drive.power_on(0.0)
    drive.on_nmt(NmtCommand.START, 0.0)
    master = Master(1)
    for control in (SHUTDOWN, SWITCH_ON, SWITCH_ON):  # alive 0, 1, 2
        drive.on_command(master.cmd(0, control), 0.0)
    # drivers/README.md: node 1, 1500 mA, enable operation, alive 3 -> 201 [4] DC 05 39 31
    assert drive.on_command(bytes.fromhex("DC053931"), 0.0) == []
    assert drive.power() == (1500, True)


def test_tpdo2_every_nth_sync_with_statusword_and_applied_current() -> None:
    drive, master = enabled(tpdo2_transmission_type=5)
    drive.on_command(master.cmd(3500, ENABLE), 0.0)  # beyond the 3000 mA limit
    kinds = []
    for k in range(1, 11):
        frames = drive.on_sync(0, 0, 0, 3000, False)
        kinds.append([c for c, _ in frames])
        if k % 5 == 0:
            slow = decode_feedback_slow(NODE, frames[1][1])
            assert slow.current_ma == 3000
            assert slow.statusword == (
                Statusword.READY_TO_SWITCH_ON
                | Statusword.SWITCHED_ON
                | Statusword.OPERATION_ENABLED
                | Statusword.INTERNAL_LIMIT_ACTIVE
            )
            assert slow.alive == k // 5 - 1
    assert kinds == [[0x183]] * 4 + [[0x183, 0x283]] + [[0x183]] * 4 + [[0x183, 0x283]]


# --------------------------------------------------------------------------- NMT


@pytest.mark.parametrize(
    ("before", "command", "after"),
    [
        (NmtState.PRE_OPERATIONAL, NmtCommand.START, NmtState.OPERATIONAL),
        (NmtState.PRE_OPERATIONAL, NmtCommand.STOP, NmtState.STOPPED),
        (NmtState.OPERATIONAL, NmtCommand.STOP, NmtState.STOPPED),
        (NmtState.OPERATIONAL, NmtCommand.ENTER_PRE_OPERATIONAL, NmtState.PRE_OPERATIONAL),
        (NmtState.STOPPED, NmtCommand.START, NmtState.OPERATIONAL),
        (NmtState.STOPPED, NmtCommand.ENTER_PRE_OPERATIONAL, NmtState.PRE_OPERATIONAL),
        (NmtState.OPERATIONAL, NmtCommand.RESET_NODE, NmtState.PRE_OPERATIONAL),
        (NmtState.STOPPED, NmtCommand.RESET_COMMUNICATION, NmtState.PRE_OPERATIONAL),
    ],
)
def test_nmt_transitions(before: NmtState, command: NmtCommand, after: NmtState) -> None:
    drive = EmulatedDrive(NODE, defaults())
    drive.power_on(0.0)
    if before is NmtState.OPERATIONAL:
        drive.on_nmt(NmtCommand.START, 0.0)
    elif before is NmtState.STOPPED:
        drive.on_nmt(NmtCommand.STOP, 0.0)
    assert drive.nmt_state is before
    out = drive.on_nmt(command, 1.0)
    assert drive.nmt_state is after
    resets = (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION)
    assert out == ([(0x703, b"\x00")] if command in resets else [])


def test_leaving_operational_switches_the_power_stage_off() -> None:
    for command in (NmtCommand.STOP, NmtCommand.ENTER_PRE_OPERATIONAL, NmtCommand.RESET_NODE):
        drive, master = enabled()
        drive.on_command(master.cmd(800, ENABLE), 0.0)
        assert drive.power() == (800, True)
        drive.on_nmt(command, 0.001)
        assert drive.power() == (0, False)
        assert drive.on_sync(*READING) == []  # no PDOs outside OPERATIONAL
        assert drive.on_command(master.cmd(800, ENABLE), 0.002) == []
        assert drive.stats.commands_rejected[RejectReason.NOT_OPERATIONAL] == 1


def test_reset_communication_restores_comm_params_reset_node_also_application() -> None:
    drive, _ = started()
    drive.set_heartbeat_producer_time_ms(10, 0.0)
    drive.set_tpdo2_transmission_type(7)
    drive.set_command_watchdog_time_ms(50, 0.0)
    drive.set_current_limit_ma(1000)
    drive.on_nmt(NmtCommand.RESET_COMMUNICATION, 0.0)
    assert drive.params == DriveSdoParams(100, 50, 50, 1000)
    drive.on_nmt(NmtCommand.RESET_NODE, 0.0)
    assert drive.params == defaults()


def test_alive_counters_restart_at_zero_after_reset() -> None:
    drive, _ = started()
    for _ in range(3):
        drive.on_sync(*READING)
    drive.on_nmt(NmtCommand.RESET_COMMUNICATION, 0.0)
    drive.on_nmt(NmtCommand.START, 0.0)
    ((_, data),) = drive.on_sync(*READING)
    assert decode_feedback_fast(NODE, data).alive == 0


def test_auto_operational_enters_operational_after_boot() -> None:
    drive = EmulatedDrive(NODE, defaults(), auto_operational=True)
    assert drive.power_on(0.0) == [(0x703, b"\x00")]
    assert drive.nmt_state is NmtState.OPERATIONAL


# --------------------------------------------------------------------------- heartbeat


def heartbeat_times(drive: EmulatedDrive, until_s: float, step_s: float = PERIOD_S) -> list[float]:
    times = []
    for k in range(1, round(until_s / step_s) + 1):
        now = k * step_s
        for cob_id, data in drive.tick(now):
            if cob_id == 0x700 + NODE:
                times.append(round(now, 9))
                assert data == bytes([drive.nmt_state])
    return times


def test_heartbeat_every_producer_time_with_the_nmt_state() -> None:
    drive, _ = started()
    assert heartbeat_times(drive, 0.5) == [0.1, 0.2, 0.3, 0.4, 0.5]


def test_heartbeat_time_change_mute_and_zero() -> None:
    drive, _ = started()
    drive.set_heartbeat_producer_time_ms(20, 0.0)
    assert heartbeat_times(drive, 0.1) == [0.02, 0.04, 0.06, 0.08, 0.1]
    drive.heartbeat_muted = True
    assert heartbeat_times(drive, 0.1) == []
    drive.heartbeat_muted = False
    drive.set_heartbeat_producer_time_ms(0, 0.0)
    assert heartbeat_times(drive, 0.2) == []


# --------------------------------------------------------------------------- watchdog


def test_watchdog_is_armed_by_the_first_valid_command_only() -> None:
    drive, master = started()
    assert emcy_codes(drive.tick(10.0)) == []  # operational, no command yet: nothing to time
    drive.on_command(master.cmd(0, 0), 10.0)
    assert emcy_codes(drive.tick(10.0 + 0.020)) == []  # exactly the watchdog time: still fine
    frames = drive.tick(10.0 + 0.021)
    assert emcy_codes(frames) == [EmcyCode.RPDO_TIMEOUT]


def test_watchdog_trip_latches_fault_sends_emcy_and_fault_reset_recovers() -> None:
    drive, master = enabled()
    last = 0.005
    drive.on_command(master.cmd(1000, ENABLE), last)
    tripped_at = None
    for k in range(1, 40):
        now = last + k * PERIOD_S
        frames = drive.tick(now)
        if frames:
            tripped_at = now
            ((cob_id, data),) = frames
            emcy = decode_emcy(NODE, data)
            assert (cob_id, emcy.error_code, emcy.error_register) == (0x083, 0x8250, 0x11)
            break
    assert tripped_at is not None
    assert 0.020 < tripped_at - last <= 0.020 + PERIOD_S + 1e-9
    assert drive.power() == (0, False)
    assert drive.status == StatusBit.FAULT | StatusBit.WATCHDOG_EXPIRED
    assert drive.statusword == Statusword.FAULT | Statusword.WATCHDOG_EXPIRED
    assert drive.error_register == 0x11
    # enable alone does not clear a latched fault
    assert drive.on_command(master.cmd(1000, ENABLE), 0.1) == []
    assert drive.power() == (0, False)
    # fault reset edge: EMCY "no error"; the drive is switch on disabled ...
    out = drive.on_command(master.cmd(0, RESET), 0.101)
    assert emcy_codes(out) == [EmcyCode.NO_ERROR]
    assert decode_emcy(NODE, out[0][1]).error_register == 0
    assert drive.status == 0 and not drive.fault
    assert drive.statusword == Statusword.SWITCH_ON_DISABLED
    # ... so enable operation alone does nothing: it takes the sequence again
    drive.on_command(master.cmd(700, ENABLE), 0.102)
    assert drive.power() == (0, False)
    for control in (SHUTDOWN, SWITCH_ON, ENABLE):
        drive.on_command(master.cmd(700, control), 0.103)
    assert drive.power() == (700, True)
    assert drive.status == StatusBit.OPERATION_ENABLED


@pytest.mark.parametrize("defect", ["crc", "repeat", "enable-alone", "length", "skip3"])
def test_invalid_commands_neither_apply_nor_feed_the_watchdog(defect: str) -> None:
    drive, master = enabled()
    drive.on_command(master.cmd(100, ENABLE), 0.0)
    good = master.cmd(900, ENABLE)
    if defect == "crc":
        bad = good[:3] + bytes([good[3] ^ 0x01])
    elif defect == "repeat":  # the counter of the last valid command again
        bad = encode_command(NODE, 900, ENABLE, (master.alive - 2) & 0xF)
    elif defect == "enable-alone":  # enable operation without switch on, valid CRC
        payload = bytes(good[:2]) + bytes([good[2] & ~int(ControlBit.SWITCH_ON)])
        bad = payload + bytes([e2e_crc8(0x200 + NODE, payload)])
    elif defect == "length":
        bad = good + b"\x00"
    else:
        bad = encode_command(NODE, 900, ENABLE, (master.alive + 3) & 0xF)
    out = drive.on_command(bad, 0.010)
    assert drive.power() == (100, True)  # setpoint unchanged
    if defect == "length":
        assert emcy_codes(out) == [EmcyCode.PDO_LENGTH_ERROR]
        assert drive.statusword & Statusword.WARNING
    else:
        assert out == []
    assert emcy_codes(drive.tick(0.0205)) == [EmcyCode.RPDO_TIMEOUT]  # 20 ms after t = 0


def test_pdo_length_error_clears_with_the_next_valid_command() -> None:
    drive, master = enabled()
    assert emcy_codes(drive.on_command(b"\x00\x00\x01", 0.0)) == [EmcyCode.PDO_LENGTH_ERROR]
    assert drive.on_command(b"\x00\x00\x01", 0.0) == []  # once per error, not per frame
    assert drive.power()[1]  # not a latched fault
    assert emcy_codes(drive.on_command(master.cmd(0, ENABLE), 0.001)) == [EmcyCode.NO_ERROR]


def test_a_small_counter_skip_is_accepted_a_large_one_is_not() -> None:
    drive, master = enabled()  # command_max_lost_frames = 1
    master.alive += 1  # one frame lost
    drive.on_command(master.cmd(200, ENABLE), 0.0)
    assert drive.power() == (200, True)
    master.alive += 2  # two lost
    drive.on_command(master.cmd(300, ENABLE), 0.0)
    assert drive.power() == (200, True)
    assert drive.stats.commands_rejected[RejectReason.SKIPPED_COUNTER] == 1


def test_watchdog_time_written_by_sdo_applies() -> None:
    drive, master = enabled()
    drive.set_command_watchdog_time_ms(5, 0.0)
    drive.on_command(master.cmd(0, ENABLE), 0.0)
    assert drive.tick(0.005) == []
    assert emcy_codes(drive.tick(0.006)) == [EmcyCode.RPDO_TIMEOUT]


# --------------------------------------------------------------------------- enable, limit


def test_current_limit_clips_and_sets_the_limit_bits() -> None:
    drive, master = enabled()
    drive.set_current_limit_ma(1000)
    drive.on_command(master.cmd(-2500, ENABLE), 0.0)
    assert drive.power() == (-1000, True)
    assert drive.status == StatusBit.OPERATION_ENABLED | StatusBit.CURRENT_LIMIT_ACTIVE
    assert drive.statusword & Statusword.INTERNAL_LIMIT_ACTIVE
    drive.on_command(master.cmd(999, ENABLE), 0.0)
    assert drive.power() == (999, True)
    assert drive.status == StatusBit.OPERATION_ENABLED


def test_quick_stop_and_enable_bit_off_cut_the_current() -> None:
    drive, master = enabled()
    drive.on_command(master.cmd(500, ENABLE | QUICK), 0.0)
    assert drive.power() == (0, False)
    assert drive.status == 0 and drive.statusword == Statusword.SWITCH_ON_DISABLED
    drive.on_command(master.cmd(500, ENABLE), 0.0)  # quick stop released: still off
    assert drive.power() == (0, False)
    drive.on_command(master.cmd(500, SHUTDOWN), 0.0)
    drive.on_command(master.cmd(500, SWITCH_ON), 0.0)
    assert drive.power() == (0, False)
    drive.on_command(master.cmd(500, ENABLE), 0.0)
    assert drive.power() == (500, True)
    drive.on_command(master.cmd(500, SWITCH_ON), 0.0)  # disable operation
    assert drive.power() == (0, False)
    drive.on_command(master.cmd(500, ENABLE), 0.0)  # from switched on: enabled again
    assert drive.power() == (500, True)


def test_injected_fault_latches_with_its_emcy_until_fault_reset() -> None:
    drive, master = enabled()
    out = drive.inject_fault(0x5000)
    assert emcy_codes(out) == [0x5000]
    assert decode_emcy(NODE, out[0][1]).error_register == 0x81
    assert drive.status == StatusBit.FAULT and drive.power() == (0, False)
    assert drive.inject_fault(0x5000) == []  # already active: no second EMCY
    assert emcy_codes(drive.on_command(master.cmd(0, RESET), 0.0)) == [EmcyCode.NO_ERROR]
    with pytest.raises(ProtocolError, match="node 3"):
        drive.inject_fault(0)


def test_a_latched_fault_ignores_commands_after_its_error_code_cleared() -> None:
    drive, master = enabled()
    drive.inject_fault(EmcyCode.PDO_LENGTH_ERROR)  # latched, with the code a valid RPDO1 clears
    out = drive.on_command(master.cmd(500, SHUTDOWN), 0.0)
    assert emcy_codes(out) == [EmcyCode.NO_ERROR] and drive.errors == ()
    for control in (SHUTDOWN, SWITCH_ON, ENABLE):  # the whole enable sequence, error-free
        drive.on_command(master.cmd(500, control), 0.0)
    assert drive.fault and drive.power() == (0, False)  # still latched: only a reset clears it
    drive.on_command(master.cmd(0, RESET), 0.0)
    for control in (SHUTDOWN, SWITCH_ON, ENABLE):
        drive.on_command(master.cmd(500, control), 0.0)
    assert not drive.fault and drive.power() == (500, True)


def test_heartbeat_consumer_times_out_with_emcy_8130() -> None:
    drive, _ = started()  # no command: the command watchdog is not armed
    drive.set_consumer_heartbeat((9 << 16) | 50)  # consume node 9, 50 ms
    assert emcy_codes(drive.tick(1.0)) == []  # not armed before the first heartbeat
    drive.on_heartbeat(9, 1.0)
    drive.on_heartbeat(8, 1.04)  # another producer: ignored
    assert emcy_codes(drive.tick(1.05)) == []
    assert emcy_codes(drive.tick(1.051)) == [EmcyCode.HEARTBEAT_ERROR]
    assert drive.fault
    with pytest.raises(ProtocolError):
        drive.set_consumer_heartbeat((200 << 16) | 50)


# --------------------------------------------------------------------------- properties

CONTROLS = st.integers(0, 15).filter(lambda c: c & 9 != 1)  # enable operation needs switch on
EVENTS = st.lists(
    st.one_of(
        st.tuples(
            st.just("cmd"),
            st.integers(-5000, 5000),
            st.integers(0, 15).filter(lambda c: c & 9 != 1),
        ),
        st.tuples(st.just("nmt"), st.sampled_from(list(NmtCommand)), st.just(0)),
        st.tuples(st.just("tick"), st.integers(1, 30), st.just(0)),
        st.tuples(st.just("limit"), st.integers(0, 3000), st.just(0)),
        st.tuples(st.just("fault"), st.just(0x5000), st.just(0)),
    ),
    max_size=60,
)


@settings(max_examples=150, deadline=None)
@given(EVENTS)
def test_power_only_when_operational_enabled_and_faultless_within_the_limit(
    events: list[tuple[str, int, int]],
) -> None:
    drive = EmulatedDrive(NODE, defaults())
    master = Master()
    now = 0.0
    drive.power_on(now)
    for kind, a, b in events:
        if kind == "cmd":
            drive.on_command(master.cmd(a, b), now)
        elif kind == "nmt":
            drive.on_nmt(a, now)
        elif kind == "tick":
            now += a * 1e-3
            drive.tick(now)
        elif kind == "limit":
            drive.set_current_limit_ma(a)
        else:
            drive.inject_fault(a)
        current, on = drive.power()
        into_ma, into_on = [7], [None]
        powers_into([drive], into_ma, into_on)  # type: ignore[list-item]
        assert (into_ma[0], into_on[0]) == (current, on)
        if on:
            assert drive.nmt_state is NmtState.OPERATIONAL
            assert not drive.fault and not drive.watchdog_expired
            assert abs(current) <= drive.params.current_limit_ma
            assert drive.status & StatusBit.OPERATION_ENABLED
        else:
            assert current == 0
            assert not drive.status & StatusBit.OPERATION_ENABLED
        assert bool(drive.status & StatusBit.FAULT) == drive.fault
        assert bool(drive.statusword & Statusword.FAULT) == drive.fault


TIMER_EVENTS = st.lists(
    st.one_of(
        st.tuples(st.just("cmd"), st.integers(-5000, 5000), CONTROLS),
        st.tuples(st.just("lost"), st.just(0), st.just(0)),  # a command that never arrives
        st.tuples(st.just("nmt"), st.sampled_from(list(NmtCommand)), st.just(0)),
        st.tuples(st.just("wait"), st.integers(1, 60), st.just(0)),
        st.tuples(st.just("watchdog"), st.integers(1, 100), st.just(0)),
        st.tuples(st.just("heartbeat"), st.integers(0, 300), st.just(0)),
        st.tuples(st.just("consume"), st.sampled_from([0, 9]), st.integers(0, 30)),
        st.tuples(st.just("produced"), st.sampled_from([8, 9]), st.just(0)),
        st.tuples(st.just("mute"), st.integers(0, 1), st.just(0)),
        st.tuples(st.just("fault"), st.just(0x5000), st.just(0)),
    ),
    max_size=50,
)


def tick_both(events: list[tuple[str, int, int]]) -> int:
    """Run ``events`` on a drive ticked every period and on one ticked only from its
    ``timers_due_s`` on (as the node does); assert they send the same frames and end in
    the same state. Returns how many periods the second one was ticked."""
    every, skipping = EmulatedDrive(NODE, defaults()), EmulatedDrive(NODE, defaults())
    master_every, master_skipping = Master(), Master()
    now = 0.0
    ticked = 0
    for drive in (every, skipping):
        drive.power_on(now)
        drive.on_nmt(NmtCommand.START, now)
    for kind, a, b in events:
        for drive, master in ((every, master_every), (skipping, master_skipping)):
            if kind == "cmd":
                drive.on_command(master.cmd(a, b), now)
            elif kind == "lost":
                master.cmd(0, 0)
            elif kind == "nmt":
                drive.on_nmt(a, now)
            elif kind == "watchdog":
                drive.set_command_watchdog_time_ms(a, now)
            elif kind == "heartbeat":
                drive.set_heartbeat_producer_time_ms(a, now)
            elif kind == "consume":
                drive.set_consumer_heartbeat((a << 16) | b if a else 0)
            elif kind == "produced":
                drive.on_heartbeat(a, now)
            elif kind == "mute":
                drive.heartbeat_muted = bool(a)
            elif kind == "fault":
                drive.inject_fault(a)
        for _ in range(a if kind == "wait" else 1):
            now += PERIOD_S
            due = now >= skipping.timers_due_s
            ticked += due
            assert every.tick(now) == (skipping.tick(now) if due else [])
        assert (every.statusword, every.status, every.power(), every.errors) == (
            skipping.statusword,
            skipping.status,
            skipping.power(),
            skipping.errors,
        )
        assert every.stats == skipping.stats
    return ticked


@settings(max_examples=200, deadline=None)
@given(TIMER_EVENTS)
def test_tick_skipped_before_timers_due_changes_nothing(events: list[tuple[str, int, int]]) -> None:
    tick_both(events)


@pytest.mark.parametrize(
    "events",
    [
        # a reset brings the heartbeat (back to its default 100 ms) forward
        [
            ("heartbeat", 300, 0),
            ("wait", 5, 0),
            ("nmt", NmtCommand.RESET_COMMUNICATION, 0),
            ("wait", 150, 0),
        ],
        # a fault reset after a watchdog trip runs the watchdog (20 ms) again
        [("cmd", 0, ENABLE), ("wait", 30, 0), ("cmd", 0, RESET), ("wait", 30, 0)],
        # the first heartbeat consumed arms the consumer (30 ms)
        [("consume", 9, 30), ("wait", 3, 0), ("produced", 9, 0), ("wait", 50, 0)],
        # a shorter watchdog time written while it runs
        [
            ("watchdog", 100, 0),
            ("cmd", 0, ENABLE),
            ("wait", 5, 0),
            ("watchdog", 5, 0),
            ("wait", 20, 0),
        ],
        # a shorter heartbeat period written
        [("heartbeat", 5, 0), ("wait", 20, 0)],
    ],
    ids=[
        "reset-heartbeat",
        "fault-reset-watchdog",
        "consumer-armed",
        "watchdog-shortened",
        "heartbeat-shortened",
    ],
)
def test_tick_skipped_before_timers_due_in_deadline_changes(
    events: list[tuple[str, int, int]],
) -> None:
    tick_both(events)


def test_timers_due_skips_most_ticks_of_a_commanded_drive() -> None:
    # a command every period: the watchdog (20 ms) and heartbeat (100 ms) are the only
    # deadlines, so the node ticks about once per 20 ms
    assert tick_both([("cmd", 100, ENABLE)] * 200) <= 200 // 15


# --------------------------------------------------------------------------- purity


@pytest.mark.parametrize(
    "module", ["berthil.emulator.drive", "berthil.emulator.faults", "berthil.emulator.publish"]
)
def test_the_pure_parts_import_no_bus_physics_or_numpy(module: str) -> None:
    heavy = ("can", "canopen", "mujoco", "numpy", "zenoh")
    code = f"import sys, {module}; print(','.join(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == "", f"{module} pulls in {out}"
