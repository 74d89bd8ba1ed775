"""Stale and forged feedback (issue 8 gap 4): no alive-counter re-sync on a rejected frame,
two valid frames in one cycle are a conflict, positions must be plausible, and a TPDO1
delayed by 16 cycles (the 4-bit counter's period) is never taken as fresh."""

from __future__ import annotations

import uuid
from collections.abc import Callable

import can
import numpy as np
import pytest
from fake_drive import make_rig

from berthil.config import BerthilConfig, load_config
from berthil.driver import DriverState, FaultReason, RejectReason
from berthil.driver.types import FeedbackSet
from berthil.protocol.codec import (
    decode_command,
    decode_feedback_fast,
    encode_command,
    encode_feedback_fast,
)
from berthil.session import LockstepSession

NODE = 2
TPDO1 = 0x180 + NODE


def config(*overrides: str) -> BerthilConfig:
    return load_config(overrides=[f"bus.channel=fc{uuid.uuid4().hex[:12]}", *overrides])


def rejected(session: LockstepSession, reason: RejectReason) -> int:
    return session.health().drives[NODE - 1].rejected[reason.value]


def forge(data: bytes | bytearray, *, alive: int | None = None, **change: int) -> bytes:
    """A copy of node 2's TPDO1 ``data`` with fields changed and a valid CRC."""
    fb = decode_feedback_fast(NODE, data)
    values = fb._asdict() | change
    if alive is not None:
        values["alive"] = alive
    return encode_feedback_fast(NODE, **values)


def on_answer(
    session: LockstepSession,
    extra: Callable[[bytes], bytes | list[bytes] | None],
    *,
    before: bool = False,
) -> list[bytes]:
    """With every TPDO1 the emulated node 2 sends, put ``extra(frame)`` on the bus too (a
    forger answering the same SYNC), after it or ``before`` it; returns the forged frames."""
    raw = session.arm.node._raw_send
    forged: list[bytes] = []

    def send(cob_id: int, data: bytes) -> None:
        frames = extra(data) if cob_id == TPDO1 else None
        if frames is None:
            frames = []
        elif isinstance(frames, bytes):
            frames = [frames]
        forged.extend(frames)
        if not before:
            raw(cob_id, data)
        for frame in frames:
            raw(cob_id, frame)
        if before:
            raw(cob_id, data)

    session.arm.node._raw_send = send  # type: ignore[method-assign]
    return forged


def test_a_flood_of_wrong_counters_rejects_only_the_forged_frames() -> None:
    """Three forged TPDO1 (valid CRC, counters that are neither due nor a chain) ahead of
    every genuine one: the old receiver re-synced to each rejected counter, so the drive's
    own frames were rejected instead."""
    with LockstepSession.from_config(config()) as session:
        session.start()

        def wrong_counters(data: bytes) -> list[bytes]:
            alive = decode_feedback_fast(NODE, data).alive
            return [forge(data, alive=(alive + shift) % 16) for shift in (5, 9, 13)]

        on_answer(session, wrong_counters, before=True)
        for _ in range(60):
            fb = session.step(np.zeros(4))
            assert fb.fresh.all() and fb.ok
        health = session.health().drives[NODE - 1]
        assert health.rejected[RejectReason.SKIPPED_COUNTER.value] == 3 * 60
        assert health.resyncs == 0 and session.health().degraded_cycles == 0


def test_a_valid_frame_sent_between_two_cycles_is_late_and_never_taken() -> None:
    with (
        LockstepSession.from_config(config()) as session,
        can.Bus(interface="virtual", channel=session.channel) as intruder,
    ):
        fb = session.start()
        last = None
        for _ in range(5):
            for msg in iter(lambda: intruder.recv(0.0), None):
                if msg.arbitration_id == TPDO1:
                    last = msg.data
            assert last is not None
            alive = (decode_feedback_fast(NODE, last).alive + 1) % 16  # the counter due next
            frame = forge(last, alive=alive, bridge_counts=12345)
            intruder.send(can.Message(arbitration_id=TPDO1, data=frame, is_extended_id=False))
            fb = session.step(np.zeros(4))
            assert fb.fresh.all() and fb.bridge_counts[NODE - 1] != 12345
        assert session.health().late_frames == 5


def test_two_different_valid_frames_in_one_cycle_are_a_conflict_and_neither_is_taken() -> None:
    with LockstepSession.from_config(config()) as session:
        fb = session.start()
        fb = session.step(np.zeros(4))
        genuine = int(fb.bridge_counts[NODE - 1])
        forged = on_answer(session, lambda data: forge(data, bridge_counts=genuine + 5000))
        sets: list[FeedbackSet] = []
        for _ in range(4):
            sets.append(session.step(np.zeros(4)))
        assert len(forged) == 4
        for fb in sets:
            assert fb.degraded and not fb.fresh[NODE - 1] and fb.fresh[[0, 2, 3]].all()
            assert abs(int(fb.bridge_counts[NODE - 1]) - genuine) < 100  # held, never forged
        assert rejected(session, RejectReason.CONFLICT) == 4
        assert sets[-1].state is DriverState.FAULT  # lost for max_missed_cycles + 1 cycles
        (fault,) = sets[-1].faults
        assert fault.reason is FaultReason.FEEDBACK_LOST  # type: ignore[union-attr]


def test_an_exact_duplicate_in_one_cycle_is_no_conflict() -> None:
    with LockstepSession.from_config(config()) as session:
        session.start()
        on_answer(session, bytes)
        for _ in range(5):
            fb = session.step(np.zeros(4))
            assert fb.fresh.all()
        assert rejected(session, RejectReason.REPEATED_COUNTER) == 5
        assert rejected(session, RejectReason.CONFLICT) == 0


def delayed_once(cycles: int) -> BerthilConfig:
    return config(
        "emulator.faults.delay=[{kinds: [tpdo1], node_ids: [2], rate: 1.0, start_s: 0.2,"
        f" duration_s: null, max_frames: 1, delay_cycles: {cycles}, delay_s: null}}]"
    )


def run_delayed(session: LockstepSession, extra_ma: np.ndarray) -> list[FeedbackSet]:
    """Gravity compensation + ``extra_ma`` from before the delayed frame until after it came
    back; each fresh value of node 2 is checked against what the emulator measured in that
    cycle."""
    plant = session.arm.simulation.plant
    hold_ma = np.array(plant.mj_data.qfrc_bias) / session.drives.torque_per_current_n_m_per_ma
    sets = []
    for _ in range(int(0.3 / session.period_s)):
        fb = session.step(hold_ma + extra_ma)
        readings = session.arm.readings()
        if fb.fresh[NODE - 1]:
            assert fb.bridge_counts[NODE - 1] == readings.bridge_counts[NODE - 1]
            q = session.drives.counts_to_rad(readings.position_counts.astype(float))
            assert fb.q_rad[NODE - 1] == q[NODE - 1]
        sets.append(fb)
    return sets


def test_a_tpdo1_delayed_by_16_cycles_is_a_conflict_when_the_arm_holds_still() -> None:
    with LockstepSession.from_config(delayed_once(16)) as session:
        session.start()
        sets = run_delayed(session, np.zeros(4))
        assert session.arm.stats().faults.delayed == 1
        held = [fb.cycle for fb in sets if not fb.fresh[NODE - 1]]
        assert len(held) == 2 and held[1] - held[0] == 16  # lost, then back as a conflict
        assert rejected(session, RejectReason.CONFLICT) == 1
        assert all(fb.state is DriverState.ENABLED for fb in sets)


def test_a_tpdo1_delayed_by_16_cycles_is_implausible_when_the_arm_moves() -> None:
    with LockstepSession.from_config(delayed_once(16)) as session:
        session.start()
        down = np.array([0.0, -1500.0, 0.0, 0.0])  # shoulder abduction swings down
        sets = run_delayed(session, down)
        assert session.arm.stats().faults.delayed == 1
        assert rejected(session, RejectReason.IMPLAUSIBLE) == 1
        assert sum(not fb.fresh[NODE - 1] for fb in sets) == 1  # only the cycle it was lost
        assert max(abs(fb.v_rad_s[NODE - 1]) for fb in sets) > 0.5


def test_a_position_jump_beyond_the_velocity_and_beyond_the_encoder_is_rejected() -> None:
    with make_rig("driver.position_jump_margin_rad=0.01") as rig:
        rig.fake.set(NODE, position_counts=100, velocity_mrad_s=0)
        fb, _ = rig.cycle()
        assert fb.fresh.all()
        rig.fake.set(NODE, position_counts=100 + 300)  # 14 mrad with no velocity
        fb, _ = rig.cycle()
        assert not fb.fresh[NODE - 1]
        rig.fake.set(NODE, position_counts=100 + 300, velocity_mrad_s=2000)  # 2 rad/s
        fb, _ = rig.cycle()  # 300 counts in 2 cycles of 2 ms at 2 rad/s: plausible
        assert fb.fresh.all()
        rig.fake.set(NODE, position_counts=70_000)  # beyond ±half a revolution
        fb, _ = rig.cycle()
        assert not fb.fresh[NODE - 1]
        drive = rig.client.health().drives[NODE - 1]
        assert drive.rejected[RejectReason.IMPLAUSIBLE.value] == 2
        assert fb.q_rad[NODE - 1] == pytest.approx(400 * 2 * np.pi / 131072)


# ------------------------------------------------------------------ applied vs commanded current


def test_a_forged_command_the_drive_applies_is_caught_by_its_applied_current() -> None:
    """A forger sends each RPDO1 of node 2 just before the master, with the master's own
    counter and 2900 mA: the drive takes it (the master's is then a repeat) while the master
    commands 100 mA. The TPDO2 of the drive says what it applies: a fault."""
    cfg = config("bus.tpdo2_every_n_syncs=5")
    with (
        can.Bus(interface="virtual", channel=cfg.bus.channel) as forger,
        LockstepSession.from_config(cfg) as session,
    ):
        session.start()

        def forge_command(t: float, cob_id: int, data: bytes, rx: bool) -> None:
            if not rx and cob_id == 0x200 + NODE:
                cmd = decode_command(NODE, data)
                frame = encode_command(NODE, 2900, cmd.control, cmd.alive)
                forger.send(can.Message(arbitration_id=cob_id, data=frame, is_extended_id=False))

        session.add_frame_tap(forge_command)
        applied = []
        for _ in range(12):
            fb = session.step(np.full(4, 100.0))
            applied.append(session.truth().applied_current_ma[NODE - 1])
            if fb.state is DriverState.FAULT:
                break
        assert 2900.0 in applied  # the attack worked on the drive ...
        (fault,) = fb.faults
        assert fault.reason is FaultReason.CURRENT_MISMATCH  # type: ignore[union-attr]
        assert fault.node_id == NODE and "2900 mA" in str(fault)  # type: ignore[union-attr]
        assert len(applied) <= 5 + 1  # ... for at most one TPDO2 period
        for _ in range(3):  # stopped: shutdown to every drive; the forger copies it
            session.step(np.full(4, 100.0))
        assert session.truth().applied_current_ma[NODE - 1] == 0.0


def test_applied_current_within_the_window_and_the_lag_is_no_fault() -> None:
    """Steps of ±2500 mA every cycle through a 2 ms current loop, commands beyond the limit,
    a TPDO2 every SYNC: the applied current always lies in the commanded range."""
    cfg = config(
        "bus.tpdo2_every_n_syncs=1",
        "bus.accept_overload=true",
        "emulator.drive.current_loop_time_constant_s=0.002",
        "driver.applied_current_window_cycles=6",
    )
    rng = np.random.default_rng(5)
    with LockstepSession.from_config(cfg) as session:
        session.start()
        for _ in range(150):
            fb = session.step(rng.choice([-4000.0, -2500.0, 0.0, 2500.0, 4000.0], size=4))
            assert fb.slow_fresh.all() and not fb.faults
