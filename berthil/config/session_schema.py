"""Config schema of the sessions (``session:`` in config/default.yaml): how the arm is run.

Lock-step needs nothing here (it is exact by construction); these values pace and
watch the real-time session. There are no defaults here: every value lives, with a
comment, in config/default.yaml.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from berthil.config.typed import bounds


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """Real-time pacing and its deadline monitor."""

    late_threshold_fraction: float = field(
        metadata=bounds(
            gt=0.0,
            le=1.0,
            doc="lateness of a SYNC, as a fraction of the period, that makes a cycle late",
        )
    )
    gil_switch_interval_s: float | None = field(
        metadata=bounds(gt=0.0, le=0.1, doc="sys.setswitchinterval while a real-time session runs")
    )
    """Python's GIL switch interval while a real-time session runs [s]; ``None`` leaves the
    interpreter's (5 ms by default)."""
    realtime_priority: int | None = field(
        metadata=bounds(ge=1, le=99, doc="SCHED_FIFO priority of the real-time threads")
    )
    """``SCHED_FIFO`` priority (1–99) of a real-time session's control thread and of the
    emulator's (and ``berthil emulate``'s hub) thread; ``None`` leaves them under the
    default scheduler. Where it is not allowed the threads run without it and a warning
    says so (:mod:`berthil.scheduling`)."""
