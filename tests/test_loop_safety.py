"""The safety monitor's checks on their own: each cause, its category, its message."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from berthil.bus.errors import BusError
from berthil.config import load_config
from berthil.control.law import ComplianceController
from berthil.driver.errors import DriveFault, FaultReason
from berthil.driver.types import DriverState, FeedbackSet
from berthil.drives import DriveSet
from berthil.loop.safety import SafetyMonitor, StopCategory, StopCause, finite_currents
from berthil.model import ArmModel


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


def feedback(q: np.ndarray, **kw: object) -> FeedbackSet:
    n = 4
    fields: dict[str, object] = {
        "cycle": 7,
        "t_sync_s": 1.0,
        "t_s": 1.0,
        "state": DriverState.ENABLED,
        "q_rad": np.asarray(q, dtype=np.float64),
        "v_rad_s": np.zeros(n),
        "bridge_counts": np.zeros(n, dtype=np.int64),
        "applied_current_ma": np.zeros(n, dtype=np.int64),
        "statusword": np.zeros(n, dtype=np.int64),
        "status": np.zeros(n, dtype=np.int64),
        "operation_enabled": np.ones(n, dtype=bool),
        "drive_fault": np.zeros(n, dtype=bool),
        "current_limit_active": np.zeros(n, dtype=bool),
        "watchdog_expired": np.zeros(n, dtype=bool),
        "fresh": np.ones(n, dtype=bool),
        "slow_fresh": np.ones(n, dtype=bool),
        "age_s": np.zeros(n),
        "degraded": False,
        "faults": (),
    }
    fields.update(kw)
    return FeedbackSet(**fields)  # type: ignore[arg-type]


def monitor(arm: ArmModel, **changes: float) -> SafetyMonitor:
    cfg = replace(load_config().controller.safety, **changes)
    return SafetyMonitor(
        cfg, arm.lower_limits_rad.tolist(), arm.upper_limits_rad.tolist(), arm.joint_names
    )


def test_faults_are_immediate_stops_with_their_cause(arm: ArmModel) -> None:
    mon = monitor(arm)
    q = arm.neutral_pose_rad
    assert mon.check_feedback(feedback(q)) is None
    cases = [
        (DriveFault(3, FaultReason.FEEDBACK_LOST, "4 cycles"), StopCause.FEEDBACK_LOST),
        (DriveFault(3, FaultReason.HEARTBEAT_LOST, "300 ms"), StopCause.FEEDBACK_LOST),
        (DriveFault(2, FaultReason.EMERGENCY, "EMCY", error_code=0x7500), StopCause.DRIVE_FAULT),
        (BusError("virtual", "x", "send", "bus off"), StopCause.BUS_ERROR),
    ]
    for fault, cause in cases:
        reason = mon.check_feedback(feedback(q, state=DriverState.FAULT, faults=(fault,)))
        assert reason is not None and reason.cause is cause
        assert reason.category is StopCategory.IMMEDIATE
        assert str(fault) in reason.message
    left = mon.check_feedback(feedback(q, state=DriverState.STOPPED))
    assert left is not None and left.cause is StopCause.DRIVE_FAULT


def test_a_joint_is_checked_once_it_has_been_inside_its_margin(arm: ArmModel) -> None:
    mon = monitor(arm, joint_limit_margin_deg=0.5)
    zero = [0.0, 0.0, 0.0]
    q = arm.neutral_pose_rad  # abduction on its +45° limit
    assert mon.check_state(feedback(q), zero) is None  # starts there: not yet armed
    q_in = q.copy()
    q_in[1] = math.radians(40.0)
    assert mon.check_state(feedback(q_in), zero) is None  # now armed
    q_out = q.copy()
    q_out[1] = math.radians(44.8)
    reason = mon.check_state(feedback(q_out), zero)
    assert reason is not None and reason.cause is StopCause.JOINT_LIMIT
    assert reason.category is StopCategory.CONTROLLED
    assert "shoulder_abduction" in reason.message
    mon.reset()
    assert mon.check_state(feedback(q_out), zero) is None  # a new run arms afresh
    assert mon.check_state(feedback(q_in), zero) is None
    reason = mon.check_state(feedback(q_out), zero)  # and checks once inside again
    assert reason is not None and reason.cause is StopCause.JOINT_LIMIT


@pytest.mark.parametrize("bad", [math.nan, 200.0])
def test_a_non_finite_or_too_large_force_estimate_stops(arm: ArmModel, bad: float) -> None:
    mon = monitor(arm, f_ext_bound_n=140.0)
    reason = mon.check_state(feedback(arm.neutral_pose_rad), [0.0, bad, 0.0])
    assert reason is not None and reason.cause is StopCause.ESTIMATE
    nan_q = arm.neutral_pose_rad.copy()
    nan_q[2] = math.nan
    reason = mon.check_state(feedback(nan_q), [0.0, 0.0, 0.0])
    assert reason is not None and reason.cause is StopCause.ESTIMATE


@pytest.mark.parametrize(("field", "index", "bad"), [("q_rad", 0, math.inf),
    ("v_rad_s", 3, math.nan), ("v_rad_s", 1, -math.inf)])  # fmt: skip
def test_non_finite_feedback_stops(arm: ArmModel, field: str, index: int, bad: float) -> None:
    mon = monitor(arm)
    q, v = arm.neutral_pose_rad.copy(), np.zeros(4)
    (q if field == "q_rad" else v)[index] = bad
    reason = mon.check_state(feedback(q, v_rad_s=v), [0.0, 0.0, 0.0])
    assert reason is not None and reason.cause is StopCause.ESTIMATE
    assert "non-finite feedback" in reason.message


def test_finite_feedback_whose_sum_overflows_is_not_called_non_finite(arm: ArmModel) -> None:
    mon = monitor(arm)
    v = np.array([1e308, 1e308, 0.0, 0.0])  # the hand-speed check is the one that stops this
    assert mon.check_state(feedback(arm.neutral_pose_rad, v_rad_s=v), [0.0, 0.0, 0.0]) is None


def test_speed_and_estimate_bounds(arm: ArmModel) -> None:
    cfg = load_config()
    ctl = ComplianceController(arm, DriveSet.load(), cfg.controller, 0.002)
    mon = monitor(arm)
    fb = feedback(arm.neutral_pose_rad)
    ctl.reset(fb.q_rad)
    ctl.xdot_m_per_s = [0.0, 0.2, 0.0]
    assert mon.check_control(fb, ctl) is None
    ctl.xdot_m_per_s = [0.2, 0.2, 0.0]  # 283 mm/s
    reason = mon.check_control(fb, ctl)
    assert reason is not None and reason.cause is StopCause.SPEED and "283 mm/s" in reason.message
    ctl.xdot_m_per_s = [0.0, 0.0, 0.0]
    for name, value in (
        ("f_hat", [0.0, 0.0, 500.0]),
        ("k_hat", [[2000.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        ("a_hat", [[math.nan, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        ("b_hat", [[0.0, 0.0, 0.0], [0.0, 0.0, math.inf], [0.0, 0.0, 0.0]]),
        ("b_hat", [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1e4, 0.0]]),
    ):
        ctl.reset(fb.q_rad)
        setattr(ctl, name, value)
        reason = mon.check_control(fb, ctl)
        assert reason is not None and reason.cause is StopCause.ESTIMATE, name
        assert {"f_hat": "‖f̂‖", "k_hat": "‖K̂‖", "a_hat": "‖Â‖", "b_hat": "‖B̂‖"}[name] in (
            reason.message
        )
    ctl.reset(fb.q_rad)
    ctl.xdot_m_per_s = [math.nan, 0.0, 0.0]
    reason = mon.check_control(fb, ctl)
    assert reason is not None and reason.cause is StopCause.SPEED


def test_finite_currents_guard() -> None:
    assert finite_currents([1.0, -2.0, 0.0, 3000.0])
    assert not finite_currents([1.0, math.nan, 0.0, 0.0])
    assert not finite_currents([math.inf, -math.inf, 0.0, 0.0])
