"""The emulated arm on a virtual bus: lock-step and real time, watchdog on the wire,
heartbeats measured on the bus, ground truth, the drive client, ``berthil emulate``."""

from __future__ import annotations

import contextlib
import statistics
import threading
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from berthil.cli.main import main
from berthil.clock import Clock, ManualClock, MonotonicClock
from berthil.config import BerthilConfig, load_config
from berthil.driver import DriverState
from berthil.driver.rawmaster import RawMaster, WireFrame
from berthil.drives import DriveSet
from berthil.emulator.errors import EmulatorError
from berthil.emulator.publish import TruthQueue
from berthil.emulator.runner import EmulatedArm, Mode
from berthil.errors import ConfigError
from berthil.paths import resolve
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    ControlBit,
    EmcyCode,
    NmtCommand,
    NmtState,
    StatusBit,
    decode_emcy,
    decode_feedback_fast,
)
from berthil.protocol.ids import FrameKind
from berthil.session import LockstepSession

NODES = (1, 2, 3, 4)
ENABLE = CONTROL_ENABLE_OPERATION  # keeps an enabled drive enabled (enable_all() enables)
RESET = int(ControlBit.FAULT_RESET)
KHZ = ("bus.control_rate_hz=1000", "bus.accept_overload=true")


def channel() -> str:
    return f"emu{uuid.uuid4().hex[:12]}"


def config(*overrides: str, ch: str) -> BerthilConfig:
    return load_config(overrides=[f"bus.channel={ch}", *overrides])


@contextlib.contextmanager
def rig(
    *overrides: str, mode: Mode = "lockstep", clock: Clock | None = None
) -> Iterator[tuple[EmulatedArm, RawMaster]]:
    """A raw master and an emulated arm (opened, not started) on a fresh channel."""
    ch = channel()
    master = RawMaster(channel=ch)
    arm = EmulatedArm(config(*overrides, ch=ch), mode=mode, clock=clock)
    try:
        arm.open()
        yield arm, master
    finally:
        arm.close()
        master.close()


def of_kind(frames: list[WireFrame], kind: FrameKind) -> list[WireFrame]:
    return [f for f in frames if f.kind is kind]


def cycle(arm: EmulatedArm, master: RawMaster) -> list[WireFrame]:
    """Lock-step: one SYNC, handled; every frame the drives answered."""
    master.sync()
    arm.pump()
    return master.frames()


def start_all(arm: EmulatedArm, master: RawMaster, *, enable: bool = False) -> None:
    master.frames()  # boot-ups
    master.nmt(NmtCommand.START)
    if enable:  # shutdown, switch on, enable operation, at 0 mA
        master.enable_all()
    arm.pump()


# --------------------------------------------------------------------------- lock-step


def test_lockstep_each_sync_advances_one_period_and_answers_with_the_readings() -> None:
    with rig(*KHZ) as (arm, master):
        boot = master.frames()
        assert [(f.cob_id, f.data) for f in boot] == [(0x700 + n, b"\x00") for n in NODES]
        start_all(arm, master)
        assert arm.time_s() == 0.0
        for k in range(1, 6):
            frames = cycle(arm, master)
            assert [f.cob_id for f in frames] == [0x181, 0x182, 0x183, 0x184]
            assert arm.simulation.time_s == pytest.approx(k * 0.001, abs=1e-12)
            readings = arm.readings()
            for i, f in enumerate(frames):
                fb = decode_feedback_fast(NODES[i], f.data)
                assert fb.position_counts == readings.position_counts[i]
                assert fb.velocity_mrad_s == readings.velocity_mrad_s[i]
                assert fb.bridge_counts == readings.bridge_counts[i]
                assert fb.status == 0
                assert fb.alive == k - 1
        assert arm.pump() == 0  # nothing sent: time stands still
        assert arm.simulation.time_s == pytest.approx(0.005, abs=1e-12)


def run_script(ch: str) -> list[tuple[int, bytes]]:
    """A fixed master script; every frame the drives sent, in order."""
    master = RawMaster(channel=ch)
    arm = EmulatedArm(config(*KHZ, ch=ch))
    try:
        arm.open()
        start_all(arm, master, enable=True)
        out: list[tuple[int, bytes]] = []
        for k in range(60):
            out += [(f.cob_id, f.data) for f in cycle(arm, master)]
            master.command_all([int(600 * np.sin(0.1 * k + j)) for j in range(4)], ENABLE)
        return out
    finally:
        arm.close()
        master.close()


def test_lockstep_is_deterministic() -> None:
    first, second = run_script(channel()), run_script(channel())
    assert len(first) == 60 * 4 + 4  # 4 TPDO1 per SYNC, TPDO2 of all 4 at SYNC 50
    assert first == second


def test_commands_latched_at_sync_are_applied_over_the_next_period() -> None:
    drives = DriveSet.load(resolve(load_config().drives.params_path))
    with rig(*KHZ) as (arm, master):
        start_all(arm, master, enable=True)
        cycle(arm, master)
        currents = [500, -300, 200, 100]
        master.command_all(currents, ENABLE)
        arm.pump()
        assert np.all(arm.truth_now().motor_torque_n_m == 0.0)  # latched, not yet applied
        frames = cycle(arm, master)
        truth = arm.truth_now()
        np.testing.assert_allclose(truth.applied_current_ma, currents)
        np.testing.assert_allclose(
            truth.motor_torque_n_m, np.array(currents) * drives.torque_per_current_n_m_per_ma
        )
        for f in frames:
            assert decode_feedback_fast(f.node_id, f.data).status == StatusBit.OPERATION_ENABLED


def test_nmt_addressed_and_broadcast() -> None:
    with rig() as (arm, master):
        start_all(arm, master)
        master.nmt(NmtCommand.STOP, 2)
        master.nmt(NmtCommand.START, 99)  # no such node: nobody moves
        master.send(0x000, b"\x01")  # malformed NMT: ignored and counted
        arm.pump()
        assert [f.cob_id for f in cycle(arm, master)] == [0x181, 0x183, 0x184]
        assert arm.status(2).nmt_state == NmtState.STOPPED
        assert arm.stats().malformed_frames == 1
        master.nmt(NmtCommand.ENTER_PRE_OPERATIONAL)
        arm.pump()
        assert cycle(arm, master) == []
        assert {arm.status(n).nmt_state for n in NODES} == {NmtState.PRE_OPERATIONAL}
        master.nmt(NmtCommand.RESET_NODE, 3)
        arm.pump()
        assert [(f.cob_id, f.data) for f in master.frames()] == [(0x703, b"\x00")]
        received = arm.stats().frames_received
        master.send(0x123, b"\x00")  # not for the drives: the bus filters keep it out
        master.send(0x183, b"\x00")  # another node's TPDO1 id: filtered as well
        assert arm.pump() == 0
        assert arm.stats().frames_received == received


# --------------------------------------------------------------------------- watchdog


def test_watchdog_trips_within_one_watchdog_time_plus_one_period_and_recovers() -> None:
    drives = DriveSet.load(resolve(load_config().drives.params_path))
    period = 0.001
    with rig(*KHZ) as (arm, master):
        start_all(arm, master, enable=True)
        cycle(arm, master)
        for _ in range(10):
            master.command_all([400] * 4, ENABLE)
            arm.pump()
            cycle(arm, master)
        master.command_all([400] * 4, ENABLE)  # the last valid command ...
        arm.pump()
        t_last = arm.time_s()  # ... handled at this drive time
        assert np.all(arm.truth_now().motor_torque_n_m != 0.0)
        trip_time = None
        emcy: list[WireFrame] = []
        for _ in range(40):  # SYNC goes on, commands do not
            t_sync = arm.time_s()
            frames = cycle(arm, master)
            emcy += of_kind(frames, FrameKind.EMCY)
            fast = of_kind(frames, FrameKind.FEEDBACK_FAST)
            status = [decode_feedback_fast(f.node_id, f.data).status for f in fast]
            if trip_time is None and all(s & StatusBit.WATCHDOG_EXPIRED for s in status):
                trip_time = t_sync
                assert status == [StatusBit.FAULT | StatusBit.WATCHDOG_EXPIRED] * 4
                assert np.all(arm.truth_now().motor_torque_n_m == 0.0)  # unpowered
            elif trip_time is None:
                assert status == [StatusBit.OPERATION_ENABLED] * 4
        assert trip_time is not None
        assert 0.020 < trip_time - t_last <= 0.020 + period + 1e-9
        assert sorted(f.cob_id for f in emcy) == [0x81, 0x82, 0x83, 0x84]
        for f in emcy:
            e = decode_emcy(f.node_id, f.data)
            assert (e.error_code, e.error_register) == (EmcyCode.RPDO_TIMEOUT, 0x11)
        assert np.all(arm.truth_now().motor_torque_n_m == 0.0)
        # fault reset, then the enable sequence: powered again
        master.command_all([0] * 4, RESET)
        arm.pump()
        resets = [decode_emcy(f.node_id, f.data).error_code for f in master.frames()]
        assert resets == [EmcyCode.NO_ERROR] * 4
        cycle(arm, master)
        master.command_all([400] * 4, ENABLE)  # enable operation alone: switch on disabled
        arm.pump()
        assert not any(arm.status(n).operation_enabled for n in NODES)
        master.enable_all([400] * 4)
        arm.pump()
        frames = cycle(arm, master)
        assert [decode_feedback_fast(f.node_id, f.data).status for f in frames] == [
            StatusBit.OPERATION_ENABLED
        ] * 4
        np.testing.assert_allclose(
            arm.truth_now().motor_torque_n_m, 400 * drives.torque_per_current_n_m_per_ma
        )


# --------------------------------------------------------------------------- heartbeats


def test_heartbeat_every_100_syncs_at_1khz_in_lockstep() -> None:
    with rig(*KHZ) as (arm, master):
        start_all(arm, master)
        beats: dict[int, list[int]] = {n: [] for n in NODES}
        for k in range(1, 351):
            for f in of_kind(cycle(arm, master), FrameKind.HEARTBEAT):
                assert f.data == bytes([NmtState.OPERATIONAL])
                beats[f.node_id].append(k)
        # sampled at SYNC k at drive time (k - 1) ms: due at 100, 200, 300 ms
        assert beats == {n: [101, 201, 301] for n in NODES}


def sdo_download_u16(master: RawMaster, node_id: int, index: int, sub: int, value: int) -> None:
    """Expedited SDO download of 2 bytes (CiA 301 command 0x2B), raw."""
    master.send(
        0x600 + node_id, bytes([0x2B, index & 0xFF, index >> 8, sub]) + value.to_bytes(4, "little")
    )


def test_heartbeat_period_measured_on_the_bus_in_real_time() -> None:
    ch = channel()
    with (
        RawMaster(channel=ch) as master,
        EmulatedArm(config(ch=ch), mode="realtime", clock=MonotonicClock()) as arm,
    ):
        arm.start()
        master.wait_for(lambda fs: len(of_kind(fs, FrameKind.HEARTBEAT)) >= 4)
        sdo_download_u16(master, 2, 0x1017, 0, 20)  # 0x1017 = 20 ms on node 2 only
        master.wait_for(lambda fs: any(f.cob_id == 0x582 for f in fs))
        frames = master.wait_for(lambda fs: sum(f.cob_id == 0x702 for f in fs) >= 12, 3.0)
        stamps = [f.timestamp for f in frames if f.cob_id == 0x702]
        gaps = np.diff(stamps)
        assert statistics.median(gaps) == pytest.approx(0.020, abs=0.004)
        others = [f for f in frames if f.cob_id == 0x701]
        assert len(others) <= 4  # node 1 still at 100 ms over the same ~0.24 s


# --------------------------------------------------------------------------- real time


def test_realtime_physics_follows_the_clock_not_the_sync() -> None:
    clock = ManualClock(50.0)
    with rig(mode="realtime", clock=clock) as (arm, master):
        period = arm.period_s
        start_all(arm, master)
        frames = cycle(arm, master)
        assert len(of_kind(frames, FrameKind.FEEDBACK_FAST)) == 4
        assert arm.simulation.time_s == 0.0  # a SYNC does not step the physics
        clock.advance(5 * period + 1e-7)
        arm.pump()
        assert arm.simulation.time_s == pytest.approx(5 * period)
        before = arm.readings().position_counts.copy()
        frames = cycle(arm, master)
        assert [decode_feedback_fast(f.node_id, f.data).position_counts for f in frames] == list(
            before
        )
        clock.advance(100 * period)
        arm.pump()  # late: at most realtime_max_catch_up_periods steps, the rest dropped
        assert arm.simulation.time_s == pytest.approx(10 * period)
        assert arm.stats().overruns == 95
        assert arm.time_s() == pytest.approx(105 * period + 1e-7)


def test_pump_is_refused_while_the_thread_runs_and_close_is_safe_twice() -> None:
    with rig() as (arm, _):
        arm.start()
        with pytest.raises(EmulatorError, match="stop"):
            arm.pump()
        arm.stop()
        assert arm.pump() == 0
        arm.close()
        arm.close()
        with pytest.raises(EmulatorError, match="closed"):
            arm.start()


def test_node_ids_must_match_the_joints() -> None:
    with pytest.raises(ConfigError, match=r"bus\.node_ids"):
        EmulatedArm(config("bus.node_ids=[1, 2, 3]", ch=channel()))


# --------------------------------------------------------------------------- ground truth


def test_ground_truth_is_published_rate_limited_to_subscribers() -> None:
    with rig(*KHZ, "emulator.truth.rate_hz=100") as (arm, master):
        queue = TruthQueue()
        arm.subscribe_truth(queue)

        def broken(_: object) -> None:
            raise RuntimeError("sink failed")

        bad = arm.subscribe_truth(broken)
        start_all(arm, master)
        for _ in range(100):
            cycle(arm, master)
        snapshots = queue.drain()
        assert len(snapshots) == 10
        np.testing.assert_allclose(np.diff([s.time_s for s in snapshots]), 0.010, atol=1e-9)
        assert arm.truth.errors and arm.truth.errors[0][0] is bad
        assert arm.truth.published == 10


def test_no_truth_is_computed_without_subscribers() -> None:
    with rig(*KHZ) as (arm, master):
        start_all(arm, master)
        for _ in range(20):
            cycle(arm, master)
        assert arm.truth.published == 0


# --------------------------------------------------------------------------- drive client

CLIENT = ("bus.tpdo2_every_n_syncs=5", "driver.stop_cycles=3")


def test_drive_client_brings_the_arm_up_and_cycles_in_lockstep() -> None:
    cfg = config(*CLIENT, ch=channel())
    with LockstepSession.from_config(cfg) as session:
        drives = session.drives
        arm = session.arm
        fb = session.start()
        assert fb.state is DriverState.ENABLED
        currents = np.array([600.0, -400.0, 300.0, -150.0])
        for _ in range(40):
            fb = session.step(currents)
            assert fb.ok, fb.faults
        truth = session.truth()
        np.testing.assert_allclose(truth.applied_current_ma, currents)
        np.testing.assert_allclose(
            truth.motor_torque_n_m, currents * drives.torque_per_current_n_m_per_ma
        )
        np.testing.assert_allclose(fb.q_rad, truth.q_rad, atol=2 * drives.rad_per_count.max())
        np.testing.assert_array_equal(fb.applied_current_ma, currents)
        health = session.health()
        assert all(d.rejected_total == 0 and d.missed_cycles == 0 for d in health.drives)
        for n in NODES:
            status = arm.status(n)
            assert status.params.tpdo2_transmission_type == 5
            assert status.params.command_watchdog_time_ms == cfg.driver.command_watchdog_time_ms
        session.client.shutdown()  # what close() does first: stop, NMT pre-operational
        arm.pump()  # lock-step: the drives handle the last frames when run
        assert {arm.status(n).nmt_state for n in NODES} == {NmtState.PRE_OPERATIONAL}


# --------------------------------------------------------------------------- CLI


def test_berthil_emulate_serves_a_master_for_the_given_duration(
    capsys: pytest.CaptureFixture[str],
) -> None:
    ch = channel()
    with RawMaster(channel=ch) as master:
        codes: list[int] = []
        thread = threading.Thread(
            target=lambda: codes.append(
                main(["emulate", "--set", f"bus.channel={ch}", "--duration-s", "1.0"])
            )
        )
        thread.start()
        try:
            master.wait_for(lambda fs: len(of_kind(fs, FrameKind.HEARTBEAT)) >= 4)
            master.nmt(NmtCommand.START)
            master.sync()
            frames = master.wait_for(lambda fs: len(of_kind(fs, FrameKind.FEEDBACK_FAST)) >= 4)
            assert sorted(f.cob_id for f in of_kind(frames, FrameKind.FEEDBACK_FAST)) == [
                0x181,
                0x182,
                0x183,
                0x184,
            ]
        finally:
            thread.join(10.0)
    assert codes == [0]
    out = capsys.readouterr().out
    assert "lockstep arm, nodes [1, 2, 3, 4]" in out
    assert "done: 1 SYNCs" in out


def test_berthil_emulate_refuses_a_bad_duration(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulate", "--duration-s", "-1"]) == 2
    assert "duration" in capsys.readouterr().err
