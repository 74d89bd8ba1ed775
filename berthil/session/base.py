"""What every session is: the :class:`Session` protocol and the sessions' errors.

A session is the drive client wired to the drives (emulated or real) and paced:
calibration, the controller, tests and benchmarks run the arm through one, so the
same code runs in deterministic lock-step, in real time against the emulator, and
against the robot.

The cycle a session runs, per :meth:`Session.step`::

    send_commands(current_ma)   # for the cycle just read; the drives latch them at
    SYNC                        # ... the next SYNC, which starts the next cycle
    collect() -> FeedbackSet    # that cycle's feedback
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from berthil.errors import BerthilError

if TYPE_CHECKING:
    import numpy.typing as npt

    from berthil.driver.health import HealthSnapshot
    from berthil.driver.receive import FrameTap
    from berthil.driver.types import FeedbackSet
    from berthil.drives import DriveSet


class SessionError(BerthilError):
    """A session was used in a way it does not allow (closed, not started)."""


class EmulatorDeadError(SessionError):
    """The emulator a session runs failed, was closed or stopped answering at all.

    Attributes:
        cycle: the client's cycle index when it was noticed.
        reason: what happened (the emulator's own error is the ``__cause__``).
    """

    def __init__(self, cycle: int, reason: str) -> None:
        self.cycle = cycle
        self.reason = reason
        super().__init__(f"the emulator is dead (cycle {cycle}): {reason}")


class Session(Protocol):
    """The arm, cycle by cycle (see the module docstring)."""

    period_s: float
    """Control period [s]."""
    drives: DriveSet
    """Joint order and unit conversions."""

    def start(self) -> FeedbackSet:
        """Connect, configure, NMT start, enable: the first ENABLED cycle's feedback."""
        ...

    def step(self, current_ma: npt.ArrayLike) -> FeedbackSet:
        """Commands for the cycle just read (shape (n,) [mA]), then the next cycle's feedback."""
        ...

    def stop(self) -> None:
        """0 mA with enable off for ``driver.stop_cycles`` cycles."""
        ...

    def close(self) -> None:
        """Stop (if cycling), release everything; safe twice."""
        ...

    def health(self) -> HealthSnapshot:
        """The client's health counters now."""
        ...

    def add_frame_tap(self, tap: FrameTap) -> None:
        """``tap(t_s, cob_id, data, is_rx)`` for every frame the master sends or receives."""
        ...


__all__ = ["EmulatorDeadError", "Session", "SessionError"]
