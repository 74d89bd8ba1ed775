"""The deadline monitor of a real-time session: how late each cycle's SYNC went out.

Each cycle has a deadline (the previous one + one control period). *Lateness* is
the clock time the SYNC was sent minus its deadline [s]; a cycle is *late* when
its lateness exceeds ``late_threshold_s``. The monitor keeps counts and the most
recent lateness samples (a ring of :data:`WINDOW` cycles) for percentiles, so it
costs O(1) per cycle and bounded memory however long the session runs.

Pure: numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

WINDOW = 1 << 17
"""Cycles whose lateness the percentiles cover (about 131 s at 1 kHz)."""


@dataclass(frozen=True, slots=True)
class DeadlineStats:
    """The deadline monitor at one moment (lateness in seconds; NaN before any cycle)."""

    cycles: int
    """Cycles measured."""
    late_cycles: int
    """Cycles whose lateness exceeded the threshold."""
    overruns: int
    """Cycles late by more than a whole period (the schedule was re-anchored)."""
    late_threshold_s: float
    lateness_p50_s: float
    lateness_p99_s: float
    lateness_max_s: float
    """Largest lateness of the whole session [s]."""

    @property
    def late_fraction(self) -> float:
        """Late cycles / cycles (0 before any cycle)."""
        return self.late_cycles / self.cycles if self.cycles else 0.0


class DeadlineMonitor:
    """Counts late cycles and keeps their lateness (see the module docstring).

    Args:
        late_threshold_s: lateness above which a cycle counts as late [s].
        period_s: the control period [s] (lateness above it is an overrun).
    """

    def __init__(self, late_threshold_s: float, period_s: float) -> None:
        if not late_threshold_s > 0.0 or not period_s > 0.0:
            raise ValueError(
                f"late_threshold_s and period_s must be > 0, got {late_threshold_s}, {period_s}"
            )
        self.late_threshold_s = late_threshold_s
        self.period_s = period_s
        self._ring = np.zeros(WINDOW, dtype=np.float64)
        self.cycles = 0
        self.late_cycles = 0
        self.overruns = 0
        self.max_lateness_s = -math.inf
        self.last_lateness_s = 0.0
        """Lateness of the latest cycle [s] (0 before any): the cycle the last feedback
        belongs to (telemetry's ``lateness_s``)."""

    def record(self, lateness_s: float) -> bool:
        """Take one cycle's lateness [s]; returns True when it was an overrun."""
        self._ring[self.cycles % WINDOW] = lateness_s
        self.last_lateness_s = lateness_s
        self.cycles += 1
        if lateness_s > self.late_threshold_s:
            self.late_cycles += 1
        if lateness_s > self.max_lateness_s:
            self.max_lateness_s = lateness_s
        if lateness_s > self.period_s:
            self.overruns += 1
            return True
        return False

    def samples(self) -> npt.NDArray[np.float64]:
        """The lateness of the last ``min(cycles, WINDOW)`` cycles [s] (a copy, any order)."""
        out: npt.NDArray[np.float64] = self._ring[: min(self.cycles, WINDOW)].copy()
        return out

    def reset(self) -> None:
        self.cycles = self.late_cycles = self.overruns = 0
        self.max_lateness_s = -math.inf
        self.last_lateness_s = 0.0

    def stats(self) -> DeadlineStats:
        n = min(self.cycles, WINDOW)
        if n:
            p50, p99 = np.percentile(self._ring[:n], [50.0, 99.0])
            worst = self.max_lateness_s
        else:
            p50 = p99 = worst = math.nan
        return DeadlineStats(
            cycles=self.cycles,
            late_cycles=self.late_cycles,
            overruns=self.overruns,
            late_threshold_s=self.late_threshold_s,
            lateness_p50_s=float(p50),
            lateness_p99_s=float(p99),
            lateness_max_s=float(worst),
        )


__all__ = ["WINDOW", "DeadlineMonitor", "DeadlineStats"]
