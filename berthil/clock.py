"""Injected time: one interface for wall-clock pacing, lock-step simulation and tests.

Every loop, timeout and deadline in berthil asks a :class:`Clock` for the time
instead of calling ``time`` itself, so the same loop runs in real time against
the robot, faster than real time against the lock-step emulator, and under a
test's full control.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A source of monotonic time [s] that can also wait."""

    def now_s(self) -> float:
        """Monotonic time [s]; only differences are meaningful."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Return once ``now_s() >= t_s`` (at once if that is already so)."""
        ...


class MonotonicClock:
    """Wall-clock time from ``time.perf_counter``; sleeps, then spins the last ~0.2 ms."""

    def __init__(self, spin_s: float = 2e-4) -> None:
        self._spin_s = spin_s

    def now_s(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t_s: float) -> None:
        remaining = t_s - time.perf_counter()
        if remaining > self._spin_s:
            time.sleep(remaining - self._spin_s)
        while time.perf_counter() < t_s:
            pass


class ManualClock:
    """Simulated time that moves only when told: lock-step runs and tests.

    ``sleep_until`` jumps straight to the requested time.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._t_s = start_s

    def now_s(self) -> float:
        return self._t_s

    def advance(self, dt_s: float) -> None:
        """Move time forward by ``dt_s`` [s] (must not be negative)."""
        if dt_s < 0.0:
            raise ValueError(f"time cannot go backwards (dt_s={dt_s})")
        self._t_s += dt_s

    def sleep_until(self, t_s: float) -> None:
        self._t_s = max(self._t_s, t_s)
