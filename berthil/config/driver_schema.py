"""Config schema of the master-side drive client (``driver:`` in config/default.yaml).

The bus itself (interface, channel, bit rate, node ids, control rate, TPDO2 rate,
heartbeat times) is ``bus:``; this section holds what the master does with it:
how long it waits, how many lost cycles it tolerates and what it writes to the
drives at bring-up. There are no defaults here: every value lives, with a
comment, in config/default.yaml.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from berthil.config.typed import bounds
from berthil.errors import ConfigError

MakeErrorFn = Callable[[str, str], ConfigError]

FEEDBACK_TIMEOUT_PERIOD_FRACTION = 0.75
"""``driver.feedback_timeout_s: null`` waits this fraction of the control period."""


@dataclass(frozen=True, slots=True)
class DriverConfig:
    """Timeouts, fault tolerance and bring-up parameters of the drive client."""

    eds_path: str
    """CANopen EDS of the drives (object dictionary for the SDO phase)."""
    feedback_timeout_s: float | None = field(
        metadata=bounds(gt=0.0, le=1.0, doc="real-time wait for one cycle's TPDOs after SYNC")
    )
    """Real-time wait for a cycle's feedback after its SYNC [s]; ``None``: a fraction
    :data:`FEEDBACK_TIMEOUT_PERIOD_FRACTION` of the control period. Must stay below the
    control period (checked by :class:`~berthil.config.schema.BerthilConfig`)."""
    max_missed_cycles: int = field(
        metadata=bounds(ge=0, le=1000, doc="consecutive cycles without feedback before a fault")
    )
    max_missed_slow: int = field(
        metadata=bounds(ge=0, le=100, doc="consecutive TPDO2 due but missing before a fault")
    )
    boot_timeout_s: float = field(
        metadata=bounds(gt=0.0, le=60.0, doc="wait for the boot-up after reset communication")
    )
    sdo_timeout_s: float = field(metadata=bounds(gt=0.0, le=10.0, doc="one SDO response"))
    enable_timeout_s: float = field(
        metadata=bounds(gt=0.0, le=60.0, doc="enable sequence until all drives report enabled")
    )
    command_watchdog_time_ms: int = field(
        metadata=bounds(ge=1, le=1000, doc="object 0x2201 written to every drive")
    )
    stop_cycles: int = field(
        metadata=bounds(ge=1, le=10_000, doc="cycles of 0 mA, enable off, sent by stop()")
    )
    applied_current_tolerance_ma: float = field(
        metadata=bounds(
            ge=0.0, le=3000.0, doc="TPDO2 applied current may leave the commanded range by this"
        )
    )
    """A drive's applied current (TPDO2) outside [min, max] of the currents commanded to it
    in the last ``applied_current_window_cycles`` cycles, widened by this, is a fault [mA]."""
    applied_current_window_cycles: int = field(
        metadata=bounds(ge=1, le=100, doc="commands a TPDO2's applied current may reflect")
    )
    """How many of the last commands the applied current may reflect: the one latched at the
    SYNC plus the drive's current-loop lag and, in real time, the emulator's phase."""
    position_jump_margin_rad: float = field(
        metadata=bounds(
            gt=0.0, le=1.0, doc="a TPDO1 position may differ from max|v| x dt by this much"
        )
    )
    """Margin of the feedback plausibility check [rad]: a TPDO1 whose position moved further
    from the last accepted one than its velocities times the time between them plus this is
    rejected (acceleration within a cycle, the drive's velocity filter, quantisation)."""

    def feedback_timeout_for(self, control_period_s: float) -> float:
        """The feedback wait at this control period [s] (``feedback_timeout_s`` or its default)."""
        if self.feedback_timeout_s is not None:
            return self.feedback_timeout_s
        return FEEDBACK_TIMEOUT_PERIOD_FRACTION * control_period_s

    def validate(self, make_error: MakeErrorFn) -> None:
        if not self.eds_path:
            raise make_error("eds_path", "must name the drives' EDS file")
