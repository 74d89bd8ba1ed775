"""The controller loop on the lock-step session against the emulator (issue 10's acceptance):
noise on, the sensed F_ext from the calibrated bridges and φ in the loop (a stand-in for
the calibration result files, ``loop_helpers.truth_estimator``, except in the holdout test,
which calibrates and identifies first as ``berthil run`` does), ground truth for scoring.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from loop_helpers import TruthRecorder, WireCommands, run_loop
from test_control_reference_model import analytic_step

from berthil.calibration import load_calibration
from berthil.calibration.results import emulated_plant_id
from berthil.cli.main import main
from berthil.config import load_config
from berthil.control.path import _null_direction
from berthil.control.trajectory import HoldTrajectory
from berthil.loop.controller import ControllerLoop, LoopState, RunResult
from berthil.loop.safety import StopCause
from berthil.model import ArmModel

CENTRE = "[0.205, 0.46, -0.355]"
HOLD_AT_CENTRE = [
    "controller.trajectory.kind=hold",
    f"controller.trajectory.center_in_base_m={CENTRE}",
]


def rms_error_m(rec: TruthRecorder, after_s: float, against: str = "x_r") -> float:
    mask = rec.running() & (rec.col("t") > after_s)
    err = rec.col("x")[mask] - rec.col(against)[mask]
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


# --------------------------------------------------------------------------- Fig. 4, posture


@pytest.fixture(scope="module")
def fig4() -> dict[str, tuple[RunResult, TruthRecorder, ControllerLoop]]:
    return {
        "posture": run_loop(["fig4_circle.yaml"], duration_s=9.0),
        "no posture": run_loop(["fig4_circle.yaml"], ["controller.posture.enabled=false"], 9.0),
    }


def test_fig4_circle_is_tracked_within_2_mm(fig4: dict) -> None:
    result, rec, _ = fig4["posture"]
    assert result.stop_reason.cause is StopCause.FINISHED
    assert result.state is LoopState.IDLE
    assert rms_error_m(rec, after_s=5.0) <= 2e-3
    assert np.all(np.abs(rec.col("current")) <= 3000.0)


def test_posture_torque_lowers_the_effort_over_the_fig4_run(fig4: dict) -> None:
    _, with_posture, _ = fig4["posture"]
    _, without, _ = fig4["no posture"]
    late = with_posture.running() & (with_posture.col("t") > 5.0)
    late_off = without.running() & (without.col("t") > 5.0)
    assert with_posture.col("effort")[late].mean() < without.col("effort")[late_off].mean() - 0.05


HOLDOUT_SEED = 104
"""An emulated arm no other test or README table uses. With φ identified from 50 cycles a
waypoint this test's circle ran at 2.07 mm RMS (`berthil run`'s 20 s: 2.17 mm; φ·W(q) up
to 6 mN·m off the plant's gravity at the circle's poses, so F_ext leaked through the dead
zone and X_d wandered from X_r at K_s = 10 N/m); with 200 (the default) 0.81 mm (20 s:
0.73 mm)."""


def test_fig4_circle_on_a_holdout_seed_with_its_own_calibration_and_identification(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 10's condition in full: calibrated and identified φ in the loop, not the
    truth's stand-in, on a seed nothing was tuned on."""
    sets = [
        f"emulator.seed={HOLDOUT_SEED}",
        f"calibration.identification.seed={HOLDOUT_SEED + 1000}",
        f"calibration.results_dir={tmp_path}",
        "calibration.weights_kg=[2.0]",  # the bridges from one weight at four poses (their
        "calibration.poses.count=4",  # scales within 0.03 %); φ by the default identification
    ]
    for command in ("calibrate", "identify"):
        assert main([command, *(x for a in sets for x in ("--set", a))]) == 0
    capsys.readouterr()
    cfg = load_config([], sets)
    model = ArmModel.from_mjcf()
    cal = load_calibration(
        cfg.calibration,
        robot=model.robot_name,
        joint_names=model.joint_names,
        emulated_plant=emulated_plant_id(cfg.emulator),
    )
    result, rec, _ = run_loop(
        ["fig4_circle.yaml"], sets, duration_s=9.0, force=lambda *_: cal.estimator
    )
    assert result.stop_reason.cause is StopCause.FINISHED
    assert rms_error_m(rec, after_s=5.0) <= 2e-3


def test_model_error_run_is_tracked_within_4_mm() -> None:
    result, rec, _ = run_loop(["model_error.yaml"], duration_s=8.0)
    assert result.stop_reason.cause is StopCause.FINISHED
    assert rms_error_m(rec, after_s=5.0) <= 4e-3


# --------------------------------------------------------------------------- Figs. 5-6


PUSH_START_S = 4.0


def _push_run(layer: str, axis: int, force_n: float, duration_s: float) -> tuple:
    peak = [0.0, 0.0, 0.0]
    peak[axis] = force_n
    step = f"{{profile: step, start_s: {PUSH_START_S}, duration_s: null, peak_force_n: {peak}}}"
    return run_loop([layer], [f"emulator.world.forces=[{step}]"], PUSH_START_S + duration_s)


def _check_step_response(run: tuple, axis: int, force_n: float, duration_s: float) -> None:
    """A step force on the held hand: X_d and X settle at F/K_s (10 %), and X_d follows the
    second-order model of eq. (8) driven by the true force (10 % RMS of its peak)."""
    _, rec, loop = run
    ref = loop.cfg.controller.reference
    m, c, k = ref.mass_kg[axis], ref.damping_n_s_per_m[axis], ref.stiffness_n_per_m[axis]
    t = rec.col("t")
    win = rec.running() & (t >= PUSH_START_S)
    tt = t[win] - PUSH_START_S
    x_d = (rec.col("x_d") - rec.col("x_r"))[win, axis]
    x = (rec.col("x") - rec.col("x_r"))[win, axis]
    expected = force_n / k
    assert 0.03 <= abs(expected) <= 0.08  # sized for 3-8 cm
    end = tt > duration_s - 0.5
    assert x_d[end].mean() == pytest.approx(expected, rel=0.10)
    assert x[end].mean() == pytest.approx(expected, rel=0.10)
    model = np.array([analytic_step(m, c, k, force_n, s)[0] for s in tt])
    assert np.sqrt(np.mean((x_d - model) ** 2)) <= 0.10 * np.max(np.abs(model))


@pytest.fixture(scope="module")
def fig6_push_x() -> tuple:
    return _push_run("push_fig6.yaml", axis=0, force_n=1.5, duration_s=4.0)


def test_fig5_pull_along_y_yields_force_over_stiffness() -> None:
    run = _push_run("push_fig5.yaml", axis=1, force_n=-0.6, duration_s=7.5)
    _check_step_response(run, axis=1, force_n=-0.6, duration_s=7.5)


def test_fig6_push_along_x_yields_force_over_stiffness(fig6_push_x: tuple) -> None:
    _check_step_response(fig6_push_x, axis=0, force_n=1.5, duration_s=4.0)


def test_null_space_motion_settles_when_the_reference_is_still() -> None:
    """Held at the circle's centre (X_r still once the approach ends at 3 s)."""
    _, rec, loop = run_loop([], HOLD_AT_CENTRE, duration_s=7.0)
    model = loop.model
    t, q, v = rec.col("t"), rec.col("q"), rec.col("v")
    null_speed = np.array(
        [
            abs(_null_direction(model.jacobian_position(qi)) @ vi)
            for qi, vi in zip(q, v, strict=True)
        ]
    )
    early = (t > 1.0) & (t < 4.0)
    late = rec.running() & (t > 6.0)
    assert null_speed[early].max() > 0.05  # the posture torque moved the self-motion ...
    assert null_speed[late].max() < 0.01  # ... and it has settled [rad/s]


# --------------------------------------------------------------------------- Fig. 7


def test_anti_windup_keeps_a_clamped_hand_from_winding_up_the_law() -> None:
    on_result, on, _ = run_loop(["windup_clamp.yaml"], duration_s=11.0)
    off_result, off, _ = run_loop(
        ["windup_clamp.yaml"], ["controller.anti_windup.enabled=false"], duration_s=11.0
    )
    t = on.col("t")
    clamp = (t >= 4.0) & (t < 9.0)
    outside = on.running() & ~clamp
    assert on_result.stop_reason.cause is StopCause.FINISHED
    assert np.all(np.abs(on.col("current")) <= 3000.0)
    assert np.mean(on.col("c")[outside] == 1.0) >= 0.95
    err = np.linalg.norm(on.col("x") - on.col("x_r"), axis=1)
    assert err[on.running() & (t > 10.8)].max() < 5e-3  # within 2 s of the release
    # Without the compensator the estimates wind up until the safety layer stops the arm.
    t_off = off.col("t")
    during = (t_off >= 4.0) & (t_off < 9.0)
    assert off.col("f_hat")[during].max() > 10.0 * on.col("f_hat")[clamp].max()
    assert off.col("k_hat")[during].max() > 10.0 * on.col("k_hat")[clamp].max()
    diverged = (StopCause.SPEED, StopCause.ESTIMATE, StopCause.JOINT_LIMIT)
    assert off_result.stop_reason.cause in diverged
    assert off_result.stop_reason.t_s < 9.0  # it diverged while clamped


@pytest.mark.parametrize("clamp_s", [2.0, 3.5])
def test_a_hand_released_away_from_its_path_comes_back_below_the_speed_limit(
    clamp_s: float,
) -> None:
    """Fig. 7's clamp released elsewhere on the circle, 2-6 cm from X_r: the hand returns
    at the bounded approach speed (no speed-limit stop) and is back within 2 s."""
    release_s = 4.0 + clamp_s
    clamp = (
        f"{{start_s: 4.0, duration_s: {clamp_s},"
        " stiffness_n_per_m: 3000.0, damping_n_s_per_m: 100.0}"
    )
    result, rec, loop = run_loop(
        ["windup_clamp.yaml"], [f"emulator.world.clamps=[{clamp}]"], duration_s=release_s + 2.5
    )
    t = rec.col("t")
    err = np.linalg.norm(rec.col("x") - rec.col("x_r"), axis=1)
    assert err[rec.running() & (np.abs(t - release_s) < 0.01)].min() > 0.02  # far off
    assert result.stop_reason.cause is StopCause.FINISHED, result.stop_reason
    after = np.flatnonzero(rec.running() & (t > release_s))
    q, v = rec.col("q"), rec.col("v")
    speed = [np.linalg.norm(rec.model.jacobian_position(q[i]) @ v[i]) for i in after]  # truth
    limit = loop.cfg.controller.safety.cartesian_speed_limit_m_per_s
    assert max(speed) < 0.9 * limit
    assert err[rec.running() & (t > release_s + 2.0)].max() < 5e-3
    assert np.all(np.abs(rec.col("current")) <= 3000.0)
    outside = rec.running() & ~((t >= 4.0) & (t < release_s))
    assert np.mean(rec.col("c")[outside] == 1.0) >= 0.95


# --------------------------------------------------------------------------- safety


@pytest.mark.parametrize(
    ("fault", "cause"),
    [
        (
            "emulator.faults.drive_faults=[{node_id: 2, error_code: 0x7500, start_s: 2.0}]",
            StopCause.DRIVE_FAULT,
        ),
        (
            "emulator.faults.drop=[{kinds: [tpdo1], node_ids: [3], rate: 1.0, start_s: 2.0,"
            " duration_s: null, max_frames: null}]",
            StopCause.FEEDBACK_LOST,
        ),
    ],
    ids=["drive fault", "feedback lost"],
)
def test_a_drive_fault_or_lost_feedback_puts_0_ma_on_every_drive_within_3_periods(
    fault: str, cause: StopCause
) -> None:
    wire = WireCommands((1, 2, 3, 4))
    result, _, loop = run_loop(
        [], [*HOLD_AT_CENTRE, fault], duration_s=4.0, prepare=lambda s: s.add_frame_tap(wire)
    )
    assert result.stop_reason.cause is cause
    assert result.state is LoopState.FAULT
    period = loop.session.period_s
    assert result.stop_reason.t_s <= 2.0 + 3 * period + 1e-9  # the loop reacted at once
    assert wire.commands[-1][0] > 2.0 + 5 * period  # the stop cycles went out
    # every command on the wire is 0 mA (or disabled) within 3 periods of the fault
    assert wire.all_zero_from(2.0) <= 2.0 + 3 * period + 1e-9


def test_a_joint_limit_breach_holds_the_pose_within_1_cm_then_disables() -> None:
    model = ArmModel.from_mjcf()
    x0 = model.position_ee_in_base(model.neutral_pose_rad)
    # 12 cm towards the shoulder: the elbow would have to flex past its -50° limit
    inward = HoldTrajectory(x0.tolist(), (x0 * (1.0 - 0.12 / np.linalg.norm(x0))).tolist(), 2.0)
    wire = WireCommands((1, 2, 3, 4))
    result, rec, loop = run_loop(
        [], duration_s=6.0, trajectory=inward, prepare=lambda s: s.add_frame_tap(wire)
    )
    reason = result.stop_reason
    assert reason.cause is StopCause.JOINT_LIMIT
    assert "elbow_flexion" in reason.message
    assert result.state is LoopState.IDLE  # controlled: held, then disabled
    stopping = np.array(rec.loop_states) == "stopping"
    assert stopping.sum() == round(loop.cfg.controller.safety.stop_hold_s / loop.session.period_s)
    x = rec.col("x")
    x_stop = x[np.argmax(stopping)]
    assert np.max(np.linalg.norm(x[stopping] - x_stop, axis=1)) < 0.01
    truth = rec.final_truth
    assert truth is not None
    assert np.linalg.norm(truth.position_ee_in_base - x_stop) < 0.01  # the brakes hold it
    assert truth.brake_engaged.all()
    assert not any(enable for *_, enable in wire.commands[-4:])  # disabled at the end


class _NanAfter:
    """An external-force estimator that turns non-finite after ``t_s`` (a failed sensor
    path); everything else is the real one's."""

    def __init__(self, real: object, session: object, t_s: float) -> None:
        self.real = real
        self.session = session
        self.t_s = t_s

    def estimate_list(self, *args: object, **kwargs: object) -> object:
        est = self.real.estimate_list(*args, **kwargs)  # type: ignore[attr-defined]
        if self.session.time_s >= self.t_s:  # type: ignore[attr-defined]
            return est._replace(f_ext_n=[math.nan, 0.0, 0.0])
        return est


def test_a_non_finite_estimate_never_reaches_the_wire() -> None:
    from loop_helpers import truth_estimator

    sent: list[list[float]] = []

    def spy(session: object) -> None:
        step = session.step  # type: ignore[attr-defined]

        def recording_step(current_ma: object) -> object:
            sent.append(list(np.asarray(current_ma, dtype=float)))
            return step(current_ma)

        session.step = recording_step  # type: ignore[attr-defined]

    result, _, _ = run_loop(
        [],
        HOLD_AT_CENTRE,
        duration_s=4.0,
        prepare=spy,
        force=lambda cfg, s, m: _NanAfter(truth_estimator(cfg, s, m), s, 2.0),  # type: ignore[arg-type,return-value]
    )
    assert result.stop_reason.cause is StopCause.ESTIMATE
    assert 2.0 <= result.stop_reason.t_s < 2.0 + 0.01
    assert len(sent) > 1000
    assert all(math.isfinite(x) for row in sent for x in row)


class _StopAt:
    """An operator (Ctrl-C) at ``t_s``: asks the loop for a clean stop."""

    def __init__(self, t_s: float) -> None:
        self.t_s = t_s

    def on_cycle(self, loop: ControllerLoop, fb: object, current_ma: object) -> None:
        if loop.t_run_s >= self.t_s:
            loop.request_stop("SIGINT")

    def on_state(self, *args: object) -> None:
        pass


def test_an_operator_stop_is_a_clean_stop_hold_then_disable() -> None:
    result, rec, _ = run_loop([], HOLD_AT_CENTRE, duration_s=10.0, observers=[_StopAt(2.0)])
    assert result.stop_reason.cause is StopCause.OPERATOR
    assert result.stop_reason.message == "SIGINT"
    assert result.state is LoopState.IDLE
    assert [s.value for _, s, _ in rec.states] == ["enabling", "running", "stopping", "idle"]
    assert rec.final_truth is not None and rec.final_truth.brake_engaged.all()
