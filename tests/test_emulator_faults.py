"""Every injected fault does what it says, as seen on the wire by a raw master.

Lock-step and pumped in the test's thread, so each SYNC's answer is known exactly.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from berthil.config import load_config
from berthil.driver.rawmaster import RawMaster, WireFrame
from berthil.emulator.errors import EmulatorError
from berthil.emulator.runner import EmulatedArm
from berthil.errors import ConfigError, ProtocolError
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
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
    encode_feedback_fast,
)
from berthil.protocol.ids import FrameKind

NODES = (1, 2, 3, 4)
ENABLE = CONTROL_ENABLE_OPERATION  # keeps an enabled drive enabled (enable_all() enables)
RESET = int(ControlBit.FAULT_RESET)
KHZ = ("bus.control_rate_hz=1000", "bus.accept_overload=true")


@contextlib.contextmanager
def rig(*overrides: str) -> Iterator[tuple[EmulatedArm, RawMaster]]:
    """Emulated arm at 1 kHz, lock-step, drives OPERATIONAL and enabled (0 mA), boot frames
    drained."""
    ch = f"emuf{uuid.uuid4().hex[:12]}"
    master = RawMaster(channel=ch)
    arm = EmulatedArm(load_config(overrides=[f"bus.channel={ch}", *KHZ, *overrides]))
    try:
        arm.open()
        master.nmt(NmtCommand.START)
        master.enable_all()
        arm.pump()
        master.frames()
        yield arm, master
    finally:
        arm.close()
        master.close()


def cycle(
    arm: EmulatedArm, master: RawMaster, currents: list[int] | None = None
) -> list[WireFrame]:
    """SYNC (+ commands to every drive when ``currents`` is given), handled; the answer."""
    master.sync()
    arm.pump()
    frames = master.frames()
    if currents is not None:
        master.command_all(currents, ENABLE)
        arm.pump()
        frames += master.frames()
    return frames


def ids(frames: list[WireFrame]) -> list[int]:
    return [f.cob_id for f in frames]


def fast(frames: list[WireFrame], node_id: int) -> list[WireFrame]:
    return [f for f in frames if f.cob_id == 0x180 + node_id]


# --------------------------------------------------------------------------- drop


def test_drop_hits_only_the_selected_node_and_stops_after_max_frames() -> None:
    with rig() as (arm, master):
        rule = arm.faults.drop(["tpdo1"], node_ids=[2], max_frames=3)
        answers = [ids(cycle(arm, master)) for _ in range(5)]
        assert answers[:3] == [[0x181, 0x183, 0x184]] * 3
        assert answers[3:] == [[0x181, 0x182, 0x183, 0x184]] * 2
        assert rule.hits == 3
        frames = cycle(arm, master)
        assert decode_feedback_fast(2, fast(frames, 2)[0].data).alive == 5  # lost, not unsent
        assert arm.stats().faults.dropped == 3


def drop_pattern(seed: int) -> list[tuple[int, int]]:
    with rig(f"emulator.faults.seed={seed}") as (arm, master):
        arm.faults.drop(["tpdo1"], rate=0.5)
        present = []
        for k in range(100):
            present += [(k, f.node_id) for f in cycle(arm, master)]
        return present


def test_drop_rate_is_seeded_and_about_right() -> None:
    first, again, other = drop_pattern(11), drop_pattern(11), drop_pattern(12)
    assert first == again
    assert first != other
    assert 400 * 0.4 < len(first) < 400 * 0.6


# --------------------------------------------------------------------------- delay, duplicate


def test_delay_by_cycles_releases_the_frame_before_the_later_answer() -> None:
    with rig() as (arm, master):
        arm.faults.delay(["tpdo1"], node_ids=[1], cycles=2, max_frames=1)
        s1, s2, s3 = (cycle(arm, master) for _ in range(3))
        assert ids(s1) == [0x182, 0x183, 0x184]
        assert [decode_feedback_fast(1, f.data).alive for f in fast(s2, 1)] == [1]
        assert [decode_feedback_fast(1, f.data).alive for f in fast(s3, 1)] == [0, 2]
        assert ids(s3)[0] == 0x181  # released first, at the start of SYNC 3


def test_delay_by_seconds_holds_a_heartbeat_back() -> None:
    with rig() as (arm, master):
        arm.faults.delay(["heartbeat"], node_ids=[3], seconds=0.05, max_frames=1)
        seen: dict[int, list[int]] = {n: [] for n in NODES}
        for k in range(1, 211):
            for f in cycle(arm, master):
                if f.kind is FrameKind.HEARTBEAT:
                    seen[f.node_id].append(k)
        # SYNC k runs at drive time (k - 1) ms: due 100 ms, held until 150 ms
        assert seen == {1: [101, 201], 2: [101, 201], 3: [151, 201], 4: [101, 201]}


def test_duplicate_sends_the_same_frame_twice() -> None:
    with rig() as (arm, master):
        arm.faults.duplicate(["tpdo1"], node_ids=[4], max_frames=2)
        for _ in range(2):
            frames = cycle(arm, master)
            assert ids(frames) == [0x181, 0x182, 0x183, 0x184, 0x184]
            assert frames[-1].data == frames[-2].data
        assert ids(cycle(arm, master)) == [0x181, 0x182, 0x183, 0x184]


def test_duplicated_commands_are_refused_as_repeated_by_the_drive() -> None:
    with rig() as (arm, master):
        arm.faults.duplicate(["rpdo1"], node_ids=[1])
        cycle(arm, master, [100] * 4)
        cycle(arm, master, [100] * 4)
        rejected = arm.status(1).stats.commands_rejected
        assert rejected[RejectReason.REPEATED_COUNTER] == 2
        assert arm.status(1).operation_enabled


# --------------------------------------------------------------------------- corrupt


def test_corrupt_keeping_the_crc_passes_the_check_with_wrong_content() -> None:
    with rig() as (arm, master):
        arm.faults.corrupt(["tpdo1"], node_ids=[1], flip_bits=3, keep_crc=True, max_frames=5)
        for k in range(5):
            frames = cycle(arm, master)
            r = arm.readings()
            honest = encode_feedback_fast(
                1,
                int(r.position_counts[0]),
                int(r.velocity_mrad_s[0]),
                int(r.bridge_counts[0]),
                StatusBit.OPERATION_ENABLED,
                k,
                saturate=True,
            )
            (got,) = fast(frames, 1)
            decode_feedback_fast(1, got.data)  # CRC and layout pass
            flipped = sum(
                bin(a ^ b).count("1") for a, b in zip(got.data[:7], honest[:7], strict=True)
            )
            assert flipped == 3
        assert arm.stats().faults.corrupted == 5


def test_corrupt_breaking_the_crc_always_fails_the_check() -> None:
    with rig() as (arm, master):
        arm.faults.corrupt(["tpdo1", "tpdo2"], flip_bits=1, max_frames=400)
        bad = 0
        for _ in range(60):
            for f in cycle(arm, master):
                if f.kind is FrameKind.FEEDBACK_FAST:
                    with pytest.raises(ProtocolError, match="CRC"):
                        decode_feedback_fast(f.node_id, f.data)
                    bad += 1
                elif f.kind is FrameKind.FEEDBACK_SLOW:
                    with pytest.raises(ProtocolError, match="CRC"):
                        decode_feedback_slow(f.node_id, f.data)
                    bad += 1
        assert bad == 60 * 4 + 4


def test_corrupted_commands_are_refused_and_starve_the_watchdog() -> None:
    with rig() as (arm, master):
        cycle(arm, master, [200] * 4)  # one valid command arms the watchdog
        arm.faults.corrupt(["rpdo1"], node_ids=[3], flip_bits=2)
        emcy: list[WireFrame] = []
        for _ in range(30):
            emcy += [f for f in cycle(arm, master, [200] * 4) if f.kind is FrameKind.EMCY]
        assert arm.status(3).stats.commands_rejected[RejectReason.BAD_CRC] == 30
        assert [(f.cob_id, decode_emcy(3, f.data).error_code) for f in emcy] == [(0x83, 0x8250)]
        assert arm.status(2).operation_enabled and not arm.status(3).operation_enabled


def test_dropped_commands_trip_the_watchdog_of_that_drive_only() -> None:
    with rig() as (arm, master):
        cycle(arm, master, [300] * 4)
        arm.faults.drop(["rpdo1"], node_ids=[2])
        emcy = []
        for _ in range(25):
            emcy += [f.cob_id for f in cycle(arm, master, [300] * 4) if f.kind is FrameKind.EMCY]
        assert emcy == [0x82]
        torque = arm.truth_now().motor_torque_n_m
        assert torque[1] == 0.0 and np.all(torque[[0, 2, 3]] != 0.0)


# --------------------------------------------------------------------------- drive-side faults


def test_saturated_bridge_for_a_duration_and_the_warning_bit() -> None:
    with rig() as (arm, master):
        with arm.locked():
            arm.node.drive(1).set_tpdo2_transmission_type(1)  # as an SDO write would
        arm.faults.bridge_fault(1, "saturated_high", duration_s=0.005)
        bridge, words = [], []
        for _ in range(8):
            frames = cycle(arm, master)
            bridge.append(decode_feedback_fast(1, fast(frames, 1)[0].data).bridge_counts)
            slow = [f for f in frames if f.cob_id == 0x281]
            words.append(decode_feedback_slow(1, slow[0].data).statusword)
        assert bridge[:5] == [32767] * 5
        assert all(abs(b) < 20000 for b in bridge[5:])
        assert [bool(w & Statusword.WARNING) for w in words] == [True] * 5 + [False] * 3


def test_stuck_bridge_holds_its_reading_while_the_torque_changes() -> None:
    with rig() as (arm, master):
        for _ in range(5):
            cycle(arm, master)
        arm.faults.bridge_fault(2, "stuck")
        with arm.locked() as em:
            em.world.push([0.0, 0.0, -30.0])  # pull the hand down: the joint torques change
        readings = []
        torques = []
        for _ in range(20):
            readings.append(
                decode_feedback_fast(2, fast(cycle(arm, master), 2)[0].data).bridge_counts
            )
            torques.append(arm.truth_now().sensor_torque_n_m[1])
        assert len(set(readings[1:])) == 1
        assert np.ptp(torques) > 0.5
        assert arm.truth_now().bridge_faults[1] == "stuck"


def test_drive_fault_sends_its_emcy_sets_the_fault_bit_and_unpowers_that_drive() -> None:
    with rig() as (arm, master):
        cycle(arm, master, [300] * 4)
        arm.faults.drive_fault(3, 0x5000)
        frames = cycle(arm, master)
        (emcy,) = [f for f in frames if f.kind is FrameKind.EMCY]
        e = decode_emcy(3, emcy.data)
        assert (emcy.cob_id, e.error_code, e.error_register) == (0x83, 0x5000, 0x81)
        assert ids(frames).index(0x83) < ids(frames).index(0x181)  # before the answer
        status = {f.node_id: decode_feedback_fast(f.node_id, f.data).status for f in frames[1:]}
        assert status == {
            1: StatusBit.OPERATION_ENABLED,
            2: StatusBit.OPERATION_ENABLED,
            3: StatusBit.FAULT,
            4: StatusBit.OPERATION_ENABLED,
        }
        cycle(arm, master, [300] * 4)  # node 3 is told to enable: its fault holds
        cycle(arm, master)
        torque = arm.truth_now().motor_torque_n_m
        assert torque[2] == 0.0 and torque[0] != 0.0
        master.command(3, 0, RESET)
        arm.pump()
        (reset,) = master.frames()
        assert decode_emcy(3, reset.data).error_code == EmcyCode.NO_ERROR


def test_heartbeat_loss_for_a_while() -> None:
    with rig() as (arm, master):
        arm.faults.heartbeat_loss(2, duration_s=0.25)
        seen: dict[int, list[int]] = {n: [] for n in NODES}
        for k in range(1, 401):
            for f in cycle(arm, master):
                if f.kind is FrameKind.HEARTBEAT:
                    assert f.data == bytes([NmtState.OPERATIONAL])
                    seen[f.node_id].append(k)
        assert seen[1] == seen[3] == seen[4] == [101, 201, 301]
        assert seen[2] == [251, 351]  # silent until 250 ms, then every 100 ms again


def test_babbling_node_is_bounded_in_time_and_count() -> None:
    with rig() as (arm, master):
        arm.faults.babble(0x001, rate_hz=5000.0, duration_s=0.010, max_frames=10_000)
        arm.faults.babble(0x002, rate_hz=5000.0, duration_s=1.0, max_frames=7)
        per_sync = []
        for _ in range(30):
            frames = cycle(arm, master)
            per_sync.append(sum(f.cob_id == 0x001 for f in frames))
            assert all(f.data == b"\x55\xaa" * 4 for f in frames if f.cob_id < 0x80)
        assert sum(per_sync) == 51  # 5000/s over [0, 10 ms], the first at the start
        assert per_sync[:10] == [1] + [5] * 9 and per_sync[11:] == [0] * 19
        assert arm.stats().faults.babbled == 51 + 7


# --------------------------------------------------------------------------- scripted


def test_faults_scripted_in_the_config_show_on_the_wire() -> None:
    with rig(
        "emulator.faults.drop=[{kinds: [tpdo1], node_ids: [3], rate: 1.0, start_s: 0.005,"
        " duration_s: 0.0025, max_frames: null}]",
        "emulator.faults.drive_faults=[{node_id: 1, error_code: 0x2310, start_s: 0.010}]",
    ) as (arm, master):
        missing, emcy = [], []
        for k in range(1, 16):
            frames = cycle(arm, master)
            if 0x183 not in ids(frames):
                missing.append(k)
            emcy += [(k, decode_emcy(1, f.data).error_code) for f in frames if f.cob_id == 0x81]
        assert missing == [5, 6, 7]  # answers sent at drive time 5, 6, 7 ms
        assert emcy == [(11, 0x2310)]  # SYNC 11 runs at 10 ms


@pytest.mark.parametrize(
    ("override", "key"),
    [
        (
            "emulator.faults.delay=[{kinds: [tpdo1], node_ids: [], rate: 1.0, start_s: 0.0,"
            " duration_s: null, max_frames: null, delay_cycles: null, delay_s: null}]",
            "emulator.faults.delay[0].delay_cycles",
        ),
        (
            "emulator.faults.drop=[{kinds: [tpdo9], node_ids: [], rate: 1.0, start_s: 0.0,"
            " duration_s: null, max_frames: null}]",
            "emulator.faults.drop[0].kinds[0]",
        ),
        (
            "emulator.faults.drop=[{kinds: [], node_ids: [], rate: 1.0, start_s: 0.0,"
            " duration_s: null, max_frames: null}]",
            "emulator.faults.drop[0].kinds",
        ),
    ],
)
def test_bad_scripted_faults_name_the_key(override: str, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert err.value.key_path == key


def test_a_scripted_fault_on_a_node_not_on_the_bus_is_refused() -> None:
    cfg = load_config(
        overrides=[
            "emulator.faults.bridges=[{node_id: 9, mode: stuck, start_s: 0.0, duration_s: null}]"
        ]
    )
    with pytest.raises(ConfigError) as err:
        EmulatedArm(cfg)
    assert err.value.key_path == "emulator.faults.bridges[0].node_id"


def test_bad_fault_api_arguments_are_refused() -> None:
    with rig() as (arm, _):
        with pytest.raises(EmulatorError, match="unknown frame kind 'tpdo3'"):
            arm.faults.drop(["tpdo3"])
        with pytest.raises(EmulatorError, match="rate"):
            arm.faults.drop(["tpdo1"], rate=1.5)
        with pytest.raises(EmulatorError, match="exactly one"):
            arm.faults.delay(["tpdo1"])
        with pytest.raises(EmulatorError, match="unknown bridge fault"):
            arm.faults.bridge_fault(1, "melted")
        with pytest.raises(EmulatorError, match="no emulated drive with node id 7"):
            arm.faults.drive_fault(7)
        with pytest.raises(EmulatorError, match="no emulated drive with node id 5"):
            arm.faults.drop(["tpdo1"], node_ids=[1, 5])
