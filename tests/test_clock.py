from __future__ import annotations

import pytest

from berthil.clock import ManualClock, MonotonicClock


def test_manual_clock_moves_only_when_told() -> None:
    clock = ManualClock(1.0)
    assert clock.now_s() == 1.0
    clock.advance(0.002)
    assert clock.now_s() == pytest.approx(1.002)
    clock.sleep_until(5.0)
    assert clock.now_s() == 5.0
    clock.sleep_until(4.0)  # in the past: no change
    assert clock.now_s() == 5.0
    with pytest.raises(ValueError, match="backwards"):
        clock.advance(-1.0)


def test_monotonic_clock_sleeps_until_the_deadline() -> None:
    clock = MonotonicClock()
    t0 = clock.now_s()
    clock.sleep_until(t0 + 0.005)
    assert clock.now_s() >= t0 + 0.005
