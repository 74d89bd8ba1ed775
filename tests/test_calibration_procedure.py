"""The procedures on a lock-step session: degenerate data refused end to end, and every
safety and validation mechanism of ``HeldArm`` (limits, tracking, settling, readings at
rest, feedback that is not ok, drive faults, saturation counting, Ctrl-C), the
operators, and the identification's rank check. Short runs near the start pose."""

from __future__ import annotations

import contextlib
import io
import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone

import numpy as np
import pytest
from calibration_helpers import LEAN_PROCEDURE

from berthil.calibration import (
    AllPosesAlikeError,
    JointNeverLoadedError,
    RankDeficientError,
    StuckBridgeError,
)
from berthil.calibration.bridge import BridgeFit, JointBridgeFit
from berthil.calibration.calibrate import calibrate_bridges
from berthil.calibration.errors import (
    ArmFaultError,
    DegradedFeedbackError,
    IllConditionedError,
    NotAtRestError,
    SettleTimeoutError,
    TargetOutsideLimitsError,
    TrackingError,
)
from berthil.calibration.identify import identify_gravity
from berthil.calibration.procedure import (
    HeldArm,
    Progress,
    PromptOperator,
    WeightChange,
    WorldOperator,
)
from berthil.calibration.results import BridgeCalibrationRecord, bridge_record_from_fit
from berthil.config import load_config
from berthil.driver.types import DriverState
from berthil.model import ArmModel
from berthil.session import LockstepSession

#: Poses a short move from the start (neutral) pose, loading every joint [deg].
NEAR_START_DEG = ((10.0, 30.0, 20.0, -30.0), (-10.0, 20.0, -20.0, -40.0), (15.0, 35.0, 40.0, -20.0))


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel.from_mjcf()


def lean_session(*extra: str) -> LockstepSession:
    return LockstepSession.from_config(load_config([], [*LEAN_PROCEDURE, *extra]))


@contextmanager
def held(model: ArmModel, *extra: str) -> Iterator[tuple[LockstepSession, HeldArm]]:
    cfg = load_config([], [*LEAN_PROCEDURE, *extra])
    with (
        LockstepSession.from_config(cfg) as session,
        HeldArm.start(session, model, cfg.calibration) as arm,
    ):
        yield session, arm


def _calibrate(session: LockstepSession, arm: HeldArm, poses_deg: object) -> None:
    calibrate_bridges(
        arm,
        WorldOperator.of_world(session.world),
        session.cfg.calibration,
        poses_rad=np.radians(np.asarray(poses_deg, dtype=float)),
    )


# --------------------------------------------------------------------------- degenerate data


def test_a_stuck_bridge_injected_through_the_fault_api_is_refused(model: ArmModel) -> None:
    with held(model) as (session, arm):
        session.arm.faults.bridge_fault(3, "stuck")  # humeral rotation's drive
        with pytest.raises(StuckBridgeError, match="stuck") as e:
            _calibrate(session, arm, NEAR_START_DEG)
    assert e.value.joint == "humeral_rotation"


def test_all_poses_alike_are_refused(model: ArmModel) -> None:
    with held(model) as (session, arm), pytest.raises(AllPosesAlikeError, match="distinct"):
        _calibrate(session, arm, [NEAR_START_DEG[0]] * 3)


def test_a_joint_the_weights_never_load_is_refused(model: ArmModel) -> None:
    """Upper arm vertical (flexion = abduction = 0): humeral rotation moves the hand only
    horizontally, a weight never changes its torque."""
    poses = ((0.0, 0.0, 45.0, -40.0), (0.0, 0.0, 45.0, -15.0), (0.0, 0.0, 45.0, 30.0))
    with held(model) as (session, arm), pytest.raises(JointNeverLoadedError) as e:
        _calibrate(session, arm, poses)
    assert e.value.joint == "humeral_rotation" and "choose poses that load it" in str(e.value)


def test_identification_refuses_an_excitation_that_does_not_determine_phi(
    model: ArmModel,
) -> None:
    """Two waypoints cannot determine the 7 terms of W: a rank error, no φ."""
    with held(model, "calibration.identification.waypoints=2") as (session, arm):
        truth = session.truth()
        bridge = _true_bridge_record(
            model, truth.bridge_scale_counts_per_n_m, truth.bridge_offset_counts
        )
        with pytest.raises(RankDeficientError, match=r"rank \d < 7 terms"):
            identify_gravity(arm, bridge, session.cfg.calibration)


def test_identification_refuses_an_ill_conditioned_excitation(model: ArmModel) -> None:
    """Six waypoints of seed 3 determine every term, but barely (condition ~3e5)."""
    with held(model, "calibration.identification.waypoints=6") as (session, arm):
        truth = session.truth()
        bridge = _true_bridge_record(
            model, truth.bridge_scale_counts_per_n_m, truth.bridge_offset_counts
        )
        with pytest.raises(IllConditionedError, match="condition number") as e:
            identify_gravity(arm, bridge, session.cfg.calibration)
    assert e.value.condition_number > 1000.0


def _true_bridge_record(
    model: ArmModel, scale: np.ndarray, offset: np.ndarray
) -> BridgeCalibrationRecord:
    """A bridge calibration record with the given numbers (the identification only
    converts counts with it)."""
    joints = {
        n: JointBridgeFit(float(s), 0.0, float(o), 0.0, 0.0, 0.0, 1.0, 1.0, 1)
        for n, s, o in zip(model.joint_names, scale, offset, strict=True)
    }
    empty = np.zeros((0, 4))
    fit = BridgeFit(joints, (), np.zeros(0, np.int64), np.zeros(0), empty, empty, empty, 1)
    return bridge_record_from_fit(
        fit,
        robot=model.robot_name,
        created_utc=datetime.now(timezone.utc),
        emulator_seed=None,
        weights_kg=(2.0,),
    )


# --------------------------------------------------------------------------- safety


def test_targets_outside_the_margin_are_refused_before_anything_moves(model: ArmModel) -> None:
    with held(model) as (session, arm):
        q = np.radians([10.0, 43.0, 0.0, -30.0])  # abduction 2° from its +45° limit
        with pytest.raises(TargetOutsideLimitsError) as e:
            _calibrate(session, arm, [*NEAR_START_DEG[:2], np.degrees(q)])  # checked first
        assert arm.stats.cycles == 0
    assert e.value.joint == "shoulder_abduction"


def test_a_blocked_arm_stops_the_run_with_a_tracking_error(model: ArmModel) -> None:
    with lean_session() as session:
        cal = session.cfg.calibration
        with (  # noqa: PT012 (the exception must leave HeldArm.start's block)
            pytest.raises(TrackingError, match="from its target"),
            HeldArm.start(session, model, cal) as arm,
        ):
            session.world.clamp(5000.0, 100.0)  # the hand held in place
            arm.move_to(np.radians(NEAR_START_DEG[2]))
        assert session.client.state is DriverState.STOPPED  # held, then disabled


def test_an_arm_that_does_not_come_to_rest_is_an_error(model: ArmModel) -> None:
    with held(model, "calibration.procedure.settle_timeout_s=1.0") as (session, arm):
        arm.move_to(np.radians(NEAR_START_DEG[0]))
        session.world.push([20.0, 20.0, 20.0], profile="ramp", duration_s=2.0)
        with pytest.raises(SettleTimeoutError, match=r"not at rest after 1 s"):
            arm.settle()


def test_a_reading_in_which_the_arm_moves_is_not_used(model: ArmModel) -> None:
    with held(model, "calibration.procedure.max_retries=0") as (session, arm):
        arm.move_to(np.radians(NEAR_START_DEG[0]))
        session.world.push([20.0, 20.0, 20.0], profile="ramp", duration_s=2.0)
        with pytest.raises(NotAtRestError, match="during a reading window"):
            arm.measure(50)


def test_a_reading_with_held_feedback_is_taken_again(model: ArmModel) -> None:
    with held(model) as (session, arm):
        arm.settle()
        session.arm.faults.drop(["tpdo1"], node_ids=[2], max_frames=1)
        q, counts = arm.measure(40)
        assert arm.stats.retries == 1 and arm.stats.degraded_cycles == 1
        assert q.shape == counts.shape == (40, 4)


def test_held_feedback_in_every_attempt_is_an_error(model: ArmModel) -> None:
    with held(model, "calibration.procedure.max_retries=0") as (session, arm):
        arm.settle()
        session.arm.faults.drop(["tpdo1"], node_ids=[2], max_frames=1)
        with pytest.raises(DegradedFeedbackError, match="held feedback"):
            arm.measure(40)


def test_a_drive_fault_stops_the_procedure(model: ArmModel) -> None:
    with lean_session() as session:
        with (  # noqa: PT012 (the exception must leave HeldArm.start's block)
            pytest.raises(ArmFaultError, match="EMCY") as e,
            HeldArm.start(session, model, session.cfg.calibration) as arm,
        ):
            session.arm.faults.drive_fault(1)
            arm.hold_for(0.1)
        assert e.value.faults and session.client.state is DriverState.FAULT
        assert np.all(session.truth().applied_current_ma == 0.0)


def test_a_fault_while_holding_on_the_way_out_is_raised_not_swallowed(model: ArmModel) -> None:
    with lean_session() as session:
        with (
            pytest.raises(ArmFaultError, match="EMCY"),
            HeldArm.start(session, model, session.cfg.calibration),
        ):
            session.arm.faults.drive_fault(2)
        assert session.client.state is DriverState.FAULT


def test_a_fault_on_the_way_out_does_not_replace_the_error_leaving(
    model: ArmModel, caplog: pytest.LogCaptureFixture
) -> None:
    with (  # noqa: PT012
        lean_session() as session,
        pytest.raises(KeyError, match="the run's own error"),
        HeldArm.start(session, model, session.cfg.calibration),
    ):
        session.arm.faults.drive_fault(2)
        raise KeyError("the run's own error")
    assert "while holding the arm on the way out" in caplog.text and "EMCY" in caplog.text


def test_current_saturation_is_counted_per_joint(model: ArmModel) -> None:
    with held(model, "calibration.procedure.max_tracking_error_deg=45") as (session, arm):
        session.world.push([0.0, 0.0, -40.0], duration_s=0.2)  # ~ 20 N·m on the shoulder
        arm.hold_for(0.2)
        sat = arm.stats.saturated_cycles.copy()
    assert sat[1] > 0 and sat[2] == 0  # abduction bears the push, humeral rotation not


def test_ctrl_c_holds_the_arm_then_disables_it(model: ArmModel) -> None:
    """A KeyboardInterrupt during the calibration: the arm is held for stop_hold_s (it
    does not drop), then the drives get 0 mA with enable off; the weight came off."""
    hold_s = 0.2
    cfg = load_config([], [*LEAN_PROCEDURE, f"calibration.procedure.stop_hold_s={hold_s}"])
    at_interrupt: list[tuple[int, np.ndarray]] = []
    with LockstepSession.from_config(cfg) as session:
        with (  # noqa: PT012 (the interrupt must leave HeldArm.start's block)
            pytest.raises(KeyboardInterrupt),
            HeldArm.start(session, model, cfg.calibration) as arm,
        ):

            def interrupt(p: Progress) -> None:
                if p.completed >= 2:  # a weight is hung now
                    at_interrupt.append((arm.stats.cycles, session.truth().q_rad))
                    raise KeyboardInterrupt

            calibrate_bridges(
                arm,
                WorldOperator.of_world(session.world),
                cfg.calibration,
                poses_rad=np.radians(NEAR_START_DEG),
                progress=interrupt,
            )
        cycles, q = at_interrupt[0]
        assert arm.stats.cycles - cycles == round(hold_s / session.period_s)  # held...
        assert np.max(np.abs(arm.feedback.q_rad - q)) < math.radians(1.0)  # ...in place
        truth = session.truth()  # ...then disabled
        assert session.client.state is DriverState.STOPPED
        assert np.all(truth.applied_current_ma == 0.0) and truth.payload_mass_kg == 0.0


# --------------------------------------------------------------------------- operators


def test_world_operator_hangs_swaps_and_takes_off_the_weights(model: ArmModel) -> None:
    with held(model) as (session, arm):
        op = WorldOperator.of_world(session.world)
        masses = []
        for change in (WeightChange(0.0, 0.5, 0, 1), WeightChange(0.5, 1.0, 0, 1)):
            op.begin(change)
            assert op.done(0.0)
            arm.hold_for(0.01)
            masses.append(session.truth().payload_mass_kg)
        assert op.close() == 0.0
        arm.hold_for(0.01)
        masses.append(session.truth().payload_mass_kg)
    assert masses == [0.5, 1.0, 0.0]


def test_prompt_operator_guides_step_by_step() -> None:
    out = io.StringIO()
    line = threading.Event()
    op = PromptOperator(wait_s=5.0, assume_done=False, out=out, read_line=lambda: str(line.wait()))
    op.begin(WeightChange(0.5, 1.0, 2, 6))
    assert "pose 3/6: take the 0.5 kg weight off, hang 1 kg" in out.getvalue()
    assert "press Enter" in out.getvalue() and not op.done(100.0)
    line.set()
    for _ in range(200):
        if op.done(0.0):
            break
        threading.Event().wait(0.005)
    assert op.done(0.0) and op.close() is None


def test_prompt_operator_non_interactive_waits_its_time() -> None:
    out = io.StringIO()
    op = PromptOperator(wait_s=2.0, assume_done=True, out=out)
    op.begin(WeightChange(0.0, 2.0, 0, 4))
    assert "hang 2 kg at the hand (assumed done in 2 s)" in out.getvalue()
    assert not op.done(1.99) and op.done(2.0)


def test_in_real_time_the_world_operator_works_under_the_emulator_lock(model: ArmModel) -> None:
    """``--mode realtime``: the emulator runs in its own thread; the weights go through
    its lock, and the arm is held in real time meanwhile."""
    import argparse

    from berthil.cli.arm_session import open_arm_session

    cfg = load_config([], [*LEAN_PROCEDURE])
    args = argparse.Namespace(mode="realtime", external=False, yes=False)
    arm_session = open_arm_session(args, cfg)
    assert arm_session.kind == "realtime" and arm_session.emulator_seed == cfg.emulator.seed
    op = arm_session.operator(args, cfg)
    session = arm_session.session
    with contextlib.closing(session), HeldArm.start(session, model, cfg.calibration) as arm:
        op.begin(WeightChange(0.0, 1.0, 0, 1))
        arm.payload_kg = 1.0
        arm.hold_for(0.1)
        hung = session.arm.truth_now().payload_mass_kg  # type: ignore[attr-defined]
        assert op.close() == 0.0
        arm.payload_kg = 0.0
        arm.hold_for(0.05)
        off = session.arm.truth_now().payload_mass_kg  # type: ignore[attr-defined]
        assert arm.stats.max_tracking_error_rad.max() < math.radians(2.0)
    assert (hung, off) == (1.0, 0.0)


def test_a_requested_stop_interrupts_between_two_cycles_and_holds(model: ArmModel) -> None:
    """The commands' Ctrl-C: the handler only raises a flag; the held arm stops at the
    next cycle boundary, holds stop_hold_s and disables (the client is never left in the
    middle of a cycle)."""
    cfg = load_config([], [*LEAN_PROCEDURE, "calibration.procedure.stop_hold_s=0.1"])
    flag = threading.Event()
    with LockstepSession.from_config(cfg) as session:
        with (  # noqa: PT012 (the interrupt must leave HeldArm.start's block)
            pytest.raises(KeyboardInterrupt),
            HeldArm.start(session, model, cfg.calibration, stop_requested=flag.is_set) as arm,
        ):
            arm.hold_for(0.02)
            flag.set()
            arm.hold_for(1.0)
        assert arm.stats.cycles == 10 + 1 + 50  # 0.02 s, the cycle that saw it, the hold
        assert session.client.state is DriverState.STOPPED


def test_ctrl_c_in_the_commands_raises_a_flag_then_a_second_one_interrupts() -> None:
    import signal

    from berthil.cli.arm_session import ctrl_c_between_cycles

    before = signal.getsignal(signal.SIGINT)
    with ctrl_c_between_cycles() as requested:
        assert not requested()
        try:
            signal.raise_signal(signal.SIGINT)  # no exception here: between cycles
        except KeyboardInterrupt:
            pytest.fail("the first Ctrl-C must only raise the flag")
        assert requested()
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before
