"""The client's value types: every way of building one gives the frozen type itself."""

from __future__ import annotations

import copy
import pickle
from dataclasses import FrozenInstanceError

import numpy as np
import pytest

from berthil.driver.types import CommandReport, DriverState, FeedbackSet, RawFeedback


def raw_feedback() -> RawFeedback:
    return RawFeedback(
        [100, -200],
        [5, -6],
        [7, 8],
        [0b1001, 0b0001],
        [10, 20],
        [0x27, 0x27],
        [True, False],
        [False, True],
        [0.5, 0.25],
        (1e-3, 2e-3),
        None,
    )


def test_feedback_sets_from_every_builder_are_frozen_feedback_sets() -> None:
    fb = FeedbackSet.from_raw(7, 0.5, 0.75, DriverState.ENABLED, raw_feedback(), True, ())
    again = fb.replace(state=DriverState.STOPPED)
    copied = copy.copy(fb)
    unpickled = pickle.loads(pickle.dumps(fb))
    built = FeedbackSet(*(getattr(fb, name) for name in ("cycle", "t_sync_s", "t_s", "state")),
                        *(getattr(fb, name) for name in (
                            "q_rad", "v_rad_s", "bridge_counts", "applied_current_ma",
                            "statusword", "status", "operation_enabled", "drive_fault",
                            "current_limit_active", "watchdog_expired", "fresh",
                            "slow_fresh", "age_s")),
                        fb.degraded, fb.faults)  # fmt: skip
    for made in (fb, again, copied, unpickled, built):
        assert type(made) is FeedbackSet
        with pytest.raises(FrozenInstanceError):
            made.cycle = 1  # type: ignore[misc]
        with pytest.raises(FrozenInstanceError):
            del made.state  # type: ignore[misc]
        np.testing.assert_array_equal(made.q_rad, [0.1, -0.4])
        np.testing.assert_array_equal(made.age_s, [0.25, 0.5])
        assert (made.cycle, made.t_sync_s, made.t_s, made.degraded) == (7, 0.5, 0.75, True)
    assert again.state is DriverState.STOPPED and fb.state is DriverState.ENABLED
    assert fb.ok is False  # degraded


def test_command_reports_from_every_builder_are_frozen_command_reports() -> None:
    clamped = np.array([False, True])
    sent = CommandReport.from_sent(3, [100, -3000], 9, clamped, True)
    given = CommandReport(3, np.array([100, -3000]), 9, clamped, True)
    for made in (sent, given, pickle.loads(pickle.dumps(sent))):
        assert type(made) is CommandReport
        with pytest.raises(FrozenInstanceError):
            made.control = 0  # type: ignore[misc]
        np.testing.assert_array_equal(made.current_ma, [100, -3000])
        assert (made.cycle, made.control, made.applied) == (3, 9, True)
        np.testing.assert_array_equal(made.clamped, clamped)
