"""Fault judging of one cycle: a pure function of what the cycle saw.

:func:`judge_cycle` takes the numbers a collect ends with (ages, streaks of lost
feedback, status bits, applied and commanded currents, the events the receive path
queued) and returns the faults the client must latch, in a fixed order: per drive
(joint order) heartbeat lost, feedback lost, slow feedback lost, then fault bit or
"operation enabled" dropped, then applied current outside the commanded range; the
queued events first. No bus, no clock, no state: a test can feed it numbers.
"""

from __future__ import annotations

from collections.abc import Sequence

from berthil.driver.errors import DriveFault, FaultReason
from berthil.protocol.codec import StatusBit

_ST_ENABLED = int(StatusBit.OPERATION_ENABLED)
_ST_FAULT = int(StatusBit.FAULT)
_ST_WATCHDOG = int(StatusBit.WATCHDOG_EXPIRED)


def judge_cycle(
    *,
    node_ids: Sequence[int],
    now_s: float,
    last_heartbeat_s: Sequence[float],
    heartbeat_consumer_time_ms: int,
    missed_streak: Sequence[int],
    max_missed_cycles: int,
    enabled: bool,
    fresh: Sequence[bool],
    status: Sequence[int],
    events: Sequence[DriveFault] = (),
    missed_slow_streak: Sequence[int] = (),
    max_missed_slow: int = 0,
    applied_current_ma: Sequence[int | None] = (),
    commanded_range_ma: Sequence[tuple[float, float]] = (),
    current_tolerance_ma: float = 0.0,
) -> list[DriveFault]:
    """The faults of one cycle.

    Args:
        node_ids: drive node ids, joint order (all sequences below are in this order).
        now_s: clock time of the collect [s].
        last_heartbeat_s: clock time of each drive's last valid heartbeat [s] (NaN: none).
        heartbeat_consumer_time_ms: a heartbeat older than this is lost [ms].
        missed_streak: consecutive cycles without a valid TPDO1, this one included.
        max_missed_cycles: a streak above this is feedback lost.
        enabled: the client was ENABLED during the cycle (fault bit and dropped
            "operation enabled" count only then, and only for fresh feedback).
        fresh: a valid TPDO1 of the drive arrived in this cycle.
        status: TPDO1 status bits (:class:`~berthil.protocol.codec.StatusBit`).
        events: faults the receive path saw in frames (EMCY, NMT state), oldest first.
        missed_slow_streak: consecutive due TPDO2 missing (empty: not judged).
        max_missed_slow: a streak above this is slow feedback lost.
        applied_current_ma: each drive's applied current from a TPDO2 of this cycle
            [mA] (``None``: none arrived); empty: not judged.
        commanded_range_ma: (min, max) of the currents commanded to each drive that the
            applied current may reflect [mA].
        current_tolerance_ma: how far the applied current may leave that range [mA].

    Returns:
        New faults, ``events`` first; empty when the cycle was healthy.
    """
    consumer_s = heartbeat_consumer_time_ms / 1000.0
    faults = list(events)
    for i, node_id in enumerate(node_ids):
        hb_age = now_s - last_heartbeat_s[i]
        if not hb_age <= consumer_s:  # NaN (never) counts as lost
            faults.append(
                DriveFault(
                    node_id,
                    FaultReason.HEARTBEAT_LOST,
                    f"last heartbeat {hb_age:.3f} s ago, consumer time"
                    f" {heartbeat_consumer_time_ms} ms",
                    t_s=now_s,
                )
            )
        if missed_streak[i] > max_missed_cycles:
            faults.append(
                DriveFault(
                    node_id,
                    FaultReason.FEEDBACK_LOST,
                    f"no valid TPDO1 for {missed_streak[i]} consecutive cycles"
                    f" (max_missed_cycles {max_missed_cycles})",
                    t_s=now_s,
                )
            )
        if missed_slow_streak and missed_slow_streak[i] > max_missed_slow:
            faults.append(
                DriveFault(
                    node_id,
                    FaultReason.SLOW_FEEDBACK_LOST,
                    f"{missed_slow_streak[i]} consecutive TPDO2 due did not arrive"
                    f" (max_missed_slow {max_missed_slow})",
                    t_s=now_s,
                )
            )
        if enabled and fresh[i]:
            bits = status[i]
            if bits & _ST_FAULT:
                faults.append(
                    DriveFault(node_id, FaultReason.DRIVE_FAULT, "TPDO1 reports fault", t_s=now_s)
                )
            elif not bits & _ST_ENABLED:
                wd = " (command watchdog expired)" if bits & _ST_WATCHDOG else ""
                faults.append(
                    DriveFault(
                        node_id,
                        FaultReason.DISABLED,
                        f"operation enabled dropped while the arm was enabled{wd}",
                        t_s=now_s,
                    )
                )
        applied = applied_current_ma[i] if applied_current_ma else None
        if applied is not None:
            low, high = commanded_range_ma[i]
            if not low - current_tolerance_ma <= applied <= high + current_tolerance_ma:
                faults.append(
                    DriveFault(
                        node_id,
                        FaultReason.CURRENT_MISMATCH,
                        f"the drive applies {applied} mA, the master commanded"
                        f" {low:g}..{high:g} mA (tolerance {current_tolerance_ma:g} mA)",
                        t_s=now_s,
                    )
                )
    return faults


__all__ = ["judge_cycle"]
