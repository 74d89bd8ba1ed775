"""The lock-step session: one thread, deterministic, the emulator answers every SYNC."""

from __future__ import annotations

import uuid
from collections.abc import Callable

import can
import numpy as np
import pytest

from berthil.config import BerthilConfig, load_config
from berthil.driver import DriverState, FaultReason
from berthil.driver.types import FeedbackSet
from berthil.protocol.codec import decode_command
from berthil.protocol.ids import COB_ID_RPDO1_BASE, COB_ID_SYNC
from berthil.session import EmulatorDeadError, LockstepSession, SessionError

Frame = tuple[float, int, bytes, bool]


def config(*overrides: str) -> BerthilConfig:
    return load_config(overrides=[f"bus.channel=ls{uuid.uuid4().hex[:12]}", *overrides])


HOLD_MA = np.array([400.0, 900.0, 50.0, -300.0])


def hold_ma(session: LockstepSession, fb: FeedbackSet) -> np.ndarray:
    """A closed loop on the feedback: a wiggle, damping, and the raw bridge counts (whose
    scale, offset and noise the emulator draws from its seed)."""
    wiggle = 200.0 * np.sin(0.01 * fb.cycle + np.arange(4))
    return HOLD_MA + wiggle - 300.0 * fb.v_rad_s + 0.02 * fb.bridge_counts


def run(cfg: BerthilConfig, cycles: int) -> tuple[list[Frame], list[np.ndarray], int]:
    """Start, push the hand at 2 s, run ``cycles`` cycles; every frame and each 100th truth."""
    frames: list[Frame] = []
    truths: list[np.ndarray] = []
    with LockstepSession.from_config(cfg) as session:
        session.add_frame_tap(lambda t, cob_id, data, rx: frames.append((t, cob_id, data, rx)))
        fb = session.start()
        session.world.push([0.0, 4.0, -2.0], profile="pulse", duration_s=0.5, start_s=2.0)
        for k in range(cycles):
            fb = session.step(hold_ma(session, fb))
            if k % 100 == 0:
                t = session.truth()
                truths.append(np.concatenate([t.q_rad, t.v_rad_per_s, [t.time_s]]))
        degraded = session.health().degraded_cycles
    return frames, truths, degraded


def test_two_runs_with_the_same_seed_give_the_same_frames_and_truth_another_seed_does_not() -> None:
    first = run(config("emulator.seed=3"), 5000)
    second = run(config("emulator.seed=3"), 5000)
    other = run(config("emulator.seed=4"), 1000)  # a prefix is enough to differ
    frames, truths, degraded = first
    assert degraded == 0  # no fault injected: the emulator answered every SYNC
    assert len(frames) > 5000 * 9  # SYNC + 4 TPDO1 + 4 RPDO1 per cycle, and more
    assert first[0] == second[0]  # frame for frame, time stamps (simulated) included
    np.testing.assert_array_equal(np.array(first[1]), np.array(second[1]))
    assert other[0] != first[0][: len(other[0])]
    assert not np.array_equal(np.array(other[1]), np.array(first[1][: len(other[1])]))
    # the push moved the arm: the truth is not a resting arm
    q = np.array(truths)[:, :4]
    assert np.ptp(q, axis=0).max() > 1e-3


def test_an_independent_virtual_listener_sees_every_frame_of_both_ends() -> None:
    cfg = config()
    seen: list[Frame] = []
    listener = can.Bus(interface="virtual", channel=cfg.bus.channel)
    try:
        with LockstepSession.from_config(cfg) as session:
            session.add_frame_tap(lambda *f: seen.append(f))
            fb = session.start()
            for _ in range(50):
                fb = session.step(hold_ma(session, fb))
        heard = []
        while (msg := listener.recv(0.0)) is not None:
            heard.append((msg.arbitration_id, bytes(msg.data)))
    finally:
        listener.shutdown()
    master_view = [(cob_id, data) for _, cob_id, data, _ in seen]
    # the listener hears both ends: exactly the master's frames plus the emulator's
    # power-on boot-ups (before the master's reset) and frames the master's filters drop
    assert [f for f in heard if f in master_view] == master_view
    assert len(heard) >= len(master_view)


def test_each_step_sends_the_commands_latched_at_the_next_sync() -> None:
    with LockstepSession.from_config(config()) as session:
        frames: list[Frame] = []
        session.add_frame_tap(lambda *f: frames.append(f))
        fb = session.start()
        assert fb.state is DriverState.ENABLED and fb.ok
        currents = np.array([500.0, -300.0, 200.0, 100.0])
        t0 = session.time_s
        fb = session.step(currents)
        assert session.time_s == pytest.approx(t0 + session.period_s, abs=1e-12)
        truth = session.truth()
        np.testing.assert_allclose(truth.applied_current_ma, currents)
        np.testing.assert_allclose(
            truth.motor_torque_n_m, currents * session.drives.torque_per_current_n_m_per_ma
        )
        # on the wire: the 4 commands, then the SYNC, then the answers
        sent = [(cob_id, data) for _, cob_id, data, rx in frames if not rx]
        commands = [decode_command(c - COB_ID_RPDO1_BASE, d) for c, d in sent[-5:-1]]
        assert [c.current_ma for c in commands] == [500, -300, 200, 100]
        assert sent[-1][0] == COB_ID_SYNC
        assert fb.fresh.all() and fb.cycle == session.cycle


def test_sdo_read_between_cycles_in_lockstep() -> None:
    with LockstepSession.from_config(config()) as session:
        fb = session.start()
        fb = session.step(np.zeros(4))
        assert session.sdo_read(2, 0x1018, 1) == 0x42455254  # vendor id
        # numpy's integers too (compiled or interpreted: berthil._native)
        assert session.sdo_read(np.int64(2), np.uint16(0x1018), np.int8(1)) == 0x42455254  # type: ignore[arg-type]
        assert session.sdo_read(3, 0x2201) == session.cfg.driver.command_watchdog_time_ms
        fb = session.step(np.zeros(4))
        assert fb.ok


def test_feedback_lost_faults_and_sends_zero_with_enable_off_on_the_wire() -> None:
    with LockstepSession.from_config(config("driver.max_missed_cycles=3")) as session:
        sent: list[tuple[int, bytes]] = []
        session.add_frame_tap(lambda t, c, d, rx: None if rx else sent.append((c, d)))
        fb = session.start()
        fb = session.step(np.full(4, 600.0))
        session.arm.faults.drop(["tpdo1"], node_ids=[3])
        states = []
        for _ in range(5):
            fb = session.step(np.full(4, 600.0))
            states.append(fb.state)
        # 3 held cycles are tolerated, the 4th faults
        assert states[:3] == [DriverState.ENABLED] * 3
        assert states[3] is DriverState.FAULT
        (fault,) = [f for f in fb.faults if getattr(f, "reason", None) is FaultReason.FEEDBACK_LOST]
        assert fault.node_id == 3
        # the collect that found it sent 0 mA, enable off, to every drive at once; the
        # 600 mA asked for afterwards never reach the wire
        commands = [(c, d) for c, d in sent if COB_ID_RPDO1_BASE < c <= COB_ID_RPDO1_BASE + 4]
        wire = [decode_command(c - COB_ID_RPDO1_BASE, d) for c, d in commands]
        assert [(c.current_ma, c.control) for c in wire[-4:]] == [(0, 0)] * 4
        assert [(c.current_ma, c.control) for c in wire[-8:-4]] == [(600, 9)] * 4  # enabled
        session.step(np.full(4, 600.0))
        wire = [decode_command(c - COB_ID_RPDO1_BASE, d) for c, d in sent if 0x200 < c <= 0x204]
        assert [(c.current_ma, c.control) for c in wire[-4:]] == [(0, 0)] * 4
        assert np.all(session.truth().applied_current_ma == 0.0)


ARRAY_FIELDS = (
    "q_rad", "v_rad_s", "bridge_counts", "applied_current_ma", "statusword", "status",
    "operation_enabled", "drive_fault", "current_limit_active", "watchdog_expired", "fresh",
    "slow_fresh", "age_s",
)  # fmt: skip


def fields_of(fb: FeedbackSet) -> dict[str, object]:
    return {name: np.array(getattr(fb, name)) for name in ARRAY_FIELDS} | {
        "scalars": (fb.cycle, fb.t_sync_s, fb.t_s, fb.state, fb.degraded, len(fb.faults))
    }


def kept_feedback(read_at_once: bool) -> tuple[list[FeedbackSet], list[dict[str, object]]]:
    """200 cycles (a drive's feedback lost from cycle 50, so values are held, then a fault
    is latched); every set kept, its fields read at once or only after the run."""
    kept: list[FeedbackSet] = []
    read: list[dict[str, object]] = []
    with LockstepSession.from_config(config("driver.max_missed_cycles=3")) as session:
        fb = session.start()
        for k in range(200):
            if k == 50:
                session.arm.faults.drop(["tpdo1"], node_ids=[2])
            fb = session.step(hold_ma(session, fb) if fb.ok else np.zeros(4))
            kept.append(fb)
            if read_at_once:
                read.append(fields_of(fb))
    if not read_at_once:
        read = [fields_of(fb) for fb in kept]
    return kept, read


def test_a_feedback_set_kept_across_cycles_keeps_its_own_cycles_values() -> None:
    # Lock-step is deterministic: the same run twice, one reading each set as it comes,
    # the other reading all of them only at the end, must see the same values.
    _, at_once = kept_feedback(read_at_once=True)
    kept, later = kept_feedback(read_at_once=False)
    assert len(at_once) == len(later) == 200
    for now, after in zip(at_once, later, strict=True):
        assert now.keys() == after.keys()
        for name, value in now.items():
            if name == "scalars":
                assert value == after[name]
            else:
                np.testing.assert_array_equal(value, after[name], err_msg=name)  # type: ignore[arg-type]
    assert not at_once[60]["fresh"][1] and at_once[60]["fresh"][0]  # type: ignore[index]
    assert at_once[-1]["drive_fault"][1]  # type: ignore[index]  # latched: feedback lost
    with pytest.raises(AttributeError):
        kept[0].cycle = 5  # type: ignore[misc]
    assert kept[-1].replace(state=DriverState.STOPPED).q_rad is kept[-1].q_rad


@pytest.mark.parametrize(
    "kill",
    [
        pytest.param(lambda s: s.arm.close(), id="closed"),
        pytest.param(lambda s: setattr(s.arm.node, "handle_frames", _raise), id="crashed"),
    ],
)
def test_a_dead_emulator_is_a_typed_error_at_once(kill: Callable[[LockstepSession], None]) -> None:
    with LockstepSession.from_config(config()) as session:
        fb = session.start()
        fb = session.step(np.zeros(4))
        kill(session)
        with pytest.raises(EmulatorDeadError) as info:
            session.step(np.zeros(4))
        assert info.value.cycle == fb.cycle + 1
        assert info.value.__cause__ is not None
        with pytest.raises(EmulatorDeadError):  # and stays dead
            session.step(np.zeros(4))
    with pytest.raises(SessionError, match="closed"):
        session.step(np.zeros(4))


def _raise(*_: object, **__: object) -> None:
    raise RuntimeError("emulator bug")


def test_lockstep_needs_a_virtual_bus() -> None:
    from berthil.errors import ConfigError

    with pytest.raises(ConfigError, match=r"bus\.interface"):
        LockstepSession.from_config(load_config(overrides=["bus.interface=socketcan"]))


def test_two_sessions_on_one_virtual_channel_are_refused() -> None:
    cfg = config()
    with (
        LockstepSession.from_config(cfg),
        pytest.raises(SessionError, match="in use by another open session"),
    ):
        LockstepSession.from_config(cfg)
    with LockstepSession.from_config(cfg) as again:  # released by close()
        assert again.channel == cfg.bus.channel
