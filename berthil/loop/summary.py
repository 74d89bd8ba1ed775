"""What a run did, from the loop alone (no ground truth): a per-cycle statistics observer.

:class:`RunStatistics` watches a :class:`~berthil.loop.controller.ControllerLoop` and keeps
what the live status and the end-of-run summary of ``berthil run`` show: the tracking
error |X − X_r| (X from the measured joint angles through the model), |F_ext|, the
anti-windup's c, the largest |current| against its limit, saturated cycles, the states,
and the session's late cycles where it has a deadline monitor (real time).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from operator import truediv
from typing import NamedTuple

from berthil.driver.types import FeedbackSet
from berthil.loop.controller import ControllerLoop, LoopState
from berthil.loop.safety import StopReason

#: The tracking error's RMS leaves out the start (the approach and the spin-up) [s].
RMS_SKIP_S = 5.0
#: Late cycles are read from a real-time session's deadline monitor this often.
LATE_EVERY_N_CYCLES = 100


class Status(NamedTuple):
    """The live status of a run (one cycle's view).

    Attributes:
        t_s: run time [s]; state: the loop state; error_m: |X − X_r| now [m];
        f_ext_n: |F_ext| now [N]; c: eq. (11)'s c now; current_fraction: largest
        |current| over its limit now (1 = on the limit); late_cycles: late so far.
    """

    t_s: float
    state: str
    error_m: float
    f_ext_n: float
    c: float
    current_fraction: float
    late_cycles: int


class RunStatistics:
    """Per-cycle statistics of one run (a :class:`~berthil.loop.controller.LoopObserver`).

    Args:
        current_limit_ma: each drive's current limit [mA], joint order.
    """

    def __init__(self, current_limit_ma: Sequence[float]) -> None:
        self._limit = [float(x) for x in current_limit_ma]
        self.cycles = 0
        self.running_cycles = 0
        self._sq_error_sum = 0.0
        self._sq_error_n = 0
        self.max_error_m = 0.0
        self.max_f_ext_n = 0.0
        self.c_one_cycles = 0
        self.min_c = 1.0
        self.max_current_fraction = 0.0
        self.saturated_cycles = 0
        self.states: list[tuple[float, str, StopReason | None]] = []
        self.late_cycles = 0
        # the last cycle's (t, state, error, |F_ext|, c, current fraction): ``last`` is
        # built from it when read (the status line reads it a few times a second)
        self._last: tuple[float, LoopState, float, float, float, float] | None = None

    def on_cycle(self, loop: ControllerLoop, fb: FeedbackSet, current_ma: Sequence[float]) -> None:
        self.cycles += 1
        t, state = loop.t_run_s, loop.state
        running = state is LoopState.RUNNING
        ctl = loop.controller
        c = ctl.c
        if running:
            (x0, x1, x2), (r0, r1, r2) = ctl.x_m, loop.x_r_m
            d0, d1, d2 = x0 - r0, x1 - r1, x2 - r2
            sq = d0 * d0 + d1 * d1 + d2 * d2
            err = math.sqrt(sq)
            self.running_cycles += 1
            if t > RMS_SKIP_S:
                self._sq_error_sum += sq
                self._sq_error_n += 1
            if err > self.max_error_m:
                self.max_error_m = err
            self.c_one_cycles += c == 1.0
            if c < self.min_c:
                self.min_c = c
            self.saturated_cycles += ctl.saturated
        else:
            err = 0.0
        f0, f1, f2 = loop.estimator.f_ext_n
        f_norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        if len(current_ma) != len(self._limit):
            raise ValueError(f"{len(current_ma)} currents for {len(self._limit)} drives")
        frac = max(map(truediv, map(abs, current_ma), self._limit))
        if f_norm > self.max_f_ext_n:
            self.max_f_ext_n = f_norm
        if frac > self.max_current_fraction:
            self.max_current_fraction = frac
        if self.cycles % LATE_EVERY_N_CYCLES == 0:
            self._read_late(loop)
        self._last = (t, state, err, f_norm, c, frac)

    @property
    def last(self) -> Status | None:
        """The live status of the last cycle seen (None before the first)."""
        if self._last is None:
            return None
        t, state, err, f_norm, c, frac = self._last
        return Status(t, state.value, err, f_norm, c, frac, self.late_cycles)

    def on_state(self, loop: ControllerLoop, state: LoopState, reason: StopReason | None) -> None:
        self.states.append((loop.t_run_s, state.value, reason))
        self._read_late(loop)

    def _read_late(self, loop: ControllerLoop) -> None:
        deadline = getattr(loop.session, "deadline_stats", None)
        if callable(deadline):
            self.late_cycles = int(deadline().late_cycles)

    @property
    def rms_error_m(self) -> float:
        """RMS of |X − X_r| over the running cycles after :data:`RMS_SKIP_S` [m] (NaN if none)."""
        if not self._sq_error_n:
            return math.nan
        return math.sqrt(self._sq_error_sum / self._sq_error_n)

    @property
    def c_one_fraction(self) -> float:
        """Share of the running cycles with c = 1 (the adaptive law alone)."""
        return self.c_one_cycles / self.running_cycles if self.running_cycles else math.nan
