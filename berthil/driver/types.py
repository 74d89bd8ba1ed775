"""What the drive client hands out: its states, one cycle's feedback, what a command sent.

Pure data (numpy arrays, no bus). :class:`FeedbackSet` is the one thing the
controller and the calibration see of the drives, once per cycle.
"""

from __future__ import annotations

from dataclasses import FrozenInstanceError
from enum import Enum
from operator import mul
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from berthil.protocol.codec import StatusBit

if TYPE_CHECKING:
    from berthil.bus.errors import BusError
    from berthil.driver.errors import DriveFault

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class DriverState(Enum):
    """Where the client is in its life cycle (see :mod:`berthil.driver.client`)."""

    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    CONFIGURING = "configuring"
    PRE_OPERATIONAL = "pre_operational"
    OPERATIONAL = "operational"
    ENABLED = "enabled"
    STOPPED = "stopped"
    FAULT = "fault"
    CLOSED = "closed"


CYCLING_STATES = frozenset(
    {DriverState.OPERATIONAL, DriverState.ENABLED, DriverState.STOPPED, DriverState.FAULT}
)
"""States in which SYNC and PDOs flow."""


class RawFeedback(NamedTuple):
    """One cycle's feedback as the receiver decoded it: Python values in joint order.

    The lists are this cycle's own copies, or lists the client shares read-only between
    cycles (``fresh`` of a healthy cycle): nothing changes them afterwards.
    """

    position_counts: list[int]
    """TPDO1 positions [counts]."""
    velocity_mrad_s: list[int]
    """TPDO1 velocities [mrad/s]."""
    bridge_counts: list[int]
    status: list[int]
    """TPDO1 status bits."""
    applied_current_ma: list[int]
    """TPDO2 applied currents [mA]."""
    statusword: list[int]
    fresh: list[bool]
    slow_fresh: list[bool]
    rx_s: list[float]
    """Clock time each drive's last valid TPDO1 was received [s]."""
    rad_per_count: tuple[float, ...]
    """Encoder resolutions [rad/count]."""
    latched_fault: tuple[bool, ...] | None
    """Drives with a fault the client latched (None: none)."""


_FIELDS = (
    "cycle",
    "t_sync_s",
    "t_s",
    "state",
    "q_rad",
    "v_rad_s",
    "bridge_counts",
    "applied_current_ma",
    "statusword",
    "status",
    "operation_enabled",
    "drive_fault",
    "current_limit_active",
    "watchdog_expired",
    "fresh",
    "slow_fresh",
    "age_s",
    "degraded",
    "faults",
)
_ARRAY_FIELDS = _FIELDS[4:17]
_ARRAY_INDEX = {name: k for k, name in enumerate(_ARRAY_FIELDS)}
_N_ARRAYS = len(_ARRAY_FIELDS)
_F8 = np.dtype(np.float64)
_MILLI = (1e-3).__mul__
"""``v * 1e-3`` (the same product) as one C call: mrad/s to rad/s."""
_ST_ENABLED = int(StatusBit.OPERATION_ENABLED)
_ST_FAULT = int(StatusBit.FAULT)
_ST_LIMIT = int(StatusBit.CURRENT_LIMIT_ACTIVE)
_ST_WATCHDOG = int(StatusBit.WATCHDOG_EXPIRED)


class _FeedbackSetSlots:
    """Where a :class:`FeedbackSet` keeps its fields (the class refuses assignment; see
    :func:`_new_feedback_set`)."""

    __slots__ = ("_arrays", "_raw", "cycle", "degraded", "faults", "state", "t_s", "t_sync_s")

    cycle: int
    """Index of the cycle, +1 per SYNC."""
    t_sync_s: float
    """Clock time the SYNC was sent [s]."""
    t_s: float
    """Clock time the set was collected [s]."""
    state: DriverState
    """Client state after this collect."""
    degraded: bool
    """At least one drive's feedback is held."""
    faults: tuple[DriveFault | BusError, ...]
    """Latched faults (empty unless ``state`` is FAULT)."""
    _arrays: list[npt.NDArray[Any] | None]
    """The array fields, in field order; None until made from ``_raw``."""
    _raw: RawFeedback | None


class FeedbackSet(_FeedbackSetSlots):
    """One cycle's feedback from all drives; arrays have shape (n,) in joint order.

    A drive whose TPDO1 did not arrive (valid) in this cycle keeps its last
    values (``fresh[i]`` False, "held") and the set is ``degraded``.

    Immutable, like a frozen dataclass: fields cannot be reassigned, and nothing the
    client does later changes a set already handed out (keep as many as you like).
    The client builds it from the cycle's decoded values (:class:`RawFeedback`) and
    makes each numpy array on first access (then keeps it): a cycle whose consumer
    reads ``q_rad`` and ``v_rad_s`` pays for two small arrays, not thirteen.

    Fields (keyword or positional, in this order, as the dataclass it was):
    ``cycle, t_sync_s, t_s, state, q_rad, v_rad_s, bridge_counts, applied_current_ma,
    statusword, status, operation_enabled, drive_fault, current_limit_active,
    watchdog_expired, fresh, slow_fresh, age_s, degraded, faults``.
    """

    __slots__ = ()

    def __new__(
        cls,
        cycle: int,
        t_sync_s: float,
        t_s: float,
        state: DriverState,
        q_rad: FloatArray,
        v_rad_s: FloatArray,
        bridge_counts: IntArray,
        applied_current_ma: IntArray,
        statusword: IntArray,
        status: IntArray,
        operation_enabled: BoolArray,
        drive_fault: BoolArray,
        current_limit_active: BoolArray,
        watchdog_expired: BoolArray,
        fresh: BoolArray,
        slow_fresh: BoolArray,
        age_s: FloatArray,
        degraded: bool,
        faults: tuple[DriveFault | BusError, ...],
    ) -> FeedbackSet:
        arrays: list[npt.NDArray[Any] | None] = [
            q_rad,
            v_rad_s,
            bridge_counts,
            applied_current_ma,
            statusword,
            status,
            operation_enabled,
            drive_fault,
            current_limit_active,
            watchdog_expired,
            fresh,
            slow_fresh,
            age_s,
        ]
        return _new_feedback_set(cycle, t_sync_s, t_s, state, degraded, faults, arrays, None)

    @staticmethod
    def from_raw(
        cycle: int,
        t_sync_s: float,
        t_s: float,
        state: DriverState,
        raw: RawFeedback,
        degraded: bool,
        faults: tuple[DriveFault | BusError, ...],
    ) -> FeedbackSet:
        """The set of one cycle's decoded values (arrays made on first access)."""
        return _new_feedback_set(
            cycle, t_sync_s, t_s, state, degraded, faults, [None] * _N_ARRAYS, raw
        )

    def replace(self, **changes: Any) -> FeedbackSet:
        """A copy with some fields changed (as :func:`dataclasses.replace`)."""
        unknown = set(changes) - set(_FIELDS)
        if unknown:
            raise TypeError(f"FeedbackSet has no field(s) {sorted(unknown)}")
        arrays = list(self._arrays)
        for name, value in changes.items():
            k = _ARRAY_INDEX.get(name)
            if k is not None:
                arrays[k] = value
        return _new_feedback_set(
            changes.get("cycle", self.cycle),
            changes.get("t_sync_s", self.t_sync_s),
            changes.get("t_s", self.t_s),
            changes.get("state", self.state),
            changes.get("degraded", self.degraded),
            changes.get("faults", self.faults),
            arrays,
            self._raw,
        )

    # ------------------------------------------------------------------ immutability

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"cannot delete field {name!r}")

    def __reduce__(self) -> tuple[type[FeedbackSet], tuple[object, ...]]:
        """Copies and pickles carry every field (arrays made first)."""
        return (type(self), tuple(getattr(self, name) for name in _FIELDS))

    def __repr__(self) -> str:
        body = ", ".join(f"{name}={getattr(self, name)!r}" for name in _FIELDS)
        return f"FeedbackSet({body})"

    # ------------------------------------------------------------------ arrays

    def _array(self, k: int) -> npt.NDArray[Any]:
        """Make array field ``k`` from the raw values (once)."""
        raw = self._raw
        if raw is None:  # built from arrays: all are there
            raise AttributeError(_ARRAY_FIELDS[k])
        a: npt.NDArray[Any]
        if k == 0:  # (q and v are read every cycle: C-level maps, the dtype positional)
            a = np.array([*map(mul, raw.position_counts, raw.rad_per_count)], _F8)
        elif k == 1:
            a = np.array([*map(_MILLI, raw.velocity_mrad_s)], _F8)
        elif k == 2:
            a = np.array(raw.bridge_counts, dtype=np.int64)
        elif k == 3:
            a = np.array(raw.applied_current_ma, dtype=np.int64)
        elif k == 4:
            a = np.array(raw.statusword, dtype=np.int64)
        elif k == 5:
            a = np.array(raw.status, dtype=np.int64)
        elif k == 6:
            a = np.array([s & _ST_ENABLED != 0 for s in raw.status], dtype=np.bool_)
        elif k == 7:
            fault = [s & _ST_FAULT != 0 for s in raw.status]
            if raw.latched_fault is not None:
                fault = [f or latched for f, latched in zip(fault, raw.latched_fault, strict=True)]
            a = np.array(fault, dtype=np.bool_)
        elif k == 8:
            a = np.array([s & _ST_LIMIT != 0 for s in raw.status], dtype=np.bool_)
        elif k == 9:
            a = np.array([s & _ST_WATCHDOG != 0 for s in raw.status], dtype=np.bool_)
        elif k == 10:
            a = np.array(raw.fresh, dtype=np.bool_)
        elif k == 11:
            a = np.array(raw.slow_fresh, dtype=np.bool_)
        else:
            now = self.t_s
            a = np.array([now - t for t in raw.rx_s], dtype=np.float64)
        self._arrays[k] = a
        return a

    @property
    def q_rad(self) -> FloatArray:
        """Joint positions [rad]."""
        a = self._arrays[0]
        return self._array(0) if a is None else a

    @property
    def v_rad_s(self) -> FloatArray:
        """Joint velocities [rad/s]."""
        a = self._arrays[1]
        return self._array(1) if a is None else a

    @property
    def bridge_counts(self) -> IntArray:
        """Raw strain-gauge bridge readings [ADC counts] (not torques: calibrate first)."""
        a = self._arrays[2]
        return self._array(2) if a is None else a

    @property
    def bridge_counts_list(self) -> list[int]:
        """:attr:`bridge_counts` as a new list of ints, for scalar math (no array made)."""
        raw = self._raw
        if raw is None or self._arrays[2] is not None:
            return self.bridge_counts.tolist()  # type: ignore[no-any-return]
        return list(raw.bridge_counts)

    @property
    def applied_current_ma(self) -> IntArray:
        """Current applied by each drive, from its last TPDO2 [mA]."""
        a = self._arrays[3]
        return self._array(3) if a is None else a

    @property
    def statusword(self) -> IntArray:
        """CiA 402 statusword, from the last TPDO2."""
        a = self._arrays[4]
        return self._array(4) if a is None else a

    @property
    def status(self) -> IntArray:
        """TPDO1 status bits, see :class:`~berthil.protocol.codec.StatusBit`."""
        a = self._arrays[5]
        return self._array(5) if a is None else a

    @property
    def operation_enabled(self) -> BoolArray:
        """TPDO1 status bit "operation enabled"."""
        a = self._arrays[6]
        return self._array(6) if a is None else a

    @property
    def drive_fault(self) -> BoolArray:
        """TPDO1 fault bit, or a fault the client latched for that drive."""
        a = self._arrays[7]
        return self._array(7) if a is None else a

    @property
    def current_limit_active(self) -> BoolArray:
        """TPDO1 status bit "current limit active"."""
        a = self._arrays[8]
        return self._array(8) if a is None else a

    @property
    def watchdog_expired(self) -> BoolArray:
        """TPDO1 status bit "command watchdog expired"."""
        a = self._arrays[9]
        return self._array(9) if a is None else a

    @property
    def fresh(self) -> BoolArray:
        """A valid TPDO1 arrived in this cycle."""
        a = self._arrays[10]
        return self._array(10) if a is None else a

    @property
    def slow_fresh(self) -> BoolArray:
        """A valid TPDO2 arrived in this cycle."""
        a = self._arrays[11]
        return self._array(11) if a is None else a

    @property
    def age_s(self) -> FloatArray:
        """Age of each drive's last valid TPDO1 at ``t_s`` [s] (NaN before the first)."""
        a = self._arrays[12]
        return self._array(12) if a is None else a

    @property
    def held(self) -> BoolArray:
        """Drives whose values were held from an earlier cycle."""
        return ~self.fresh

    @property
    def ok(self) -> bool:
        """Enabled, no fault, every drive fresh: the controller may act on this set."""
        return self.state is DriverState.ENABLED and not self.degraded


class _CommandReportSlots:
    """Where a :class:`CommandReport` keeps its fields (see :func:`_new_command_report`)."""

    __slots__ = ("_current_ma", "_sent", "applied", "clamped", "control", "cycle")

    cycle: int
    control: int
    """Control bits sent to every drive (:class:`~berthil.protocol.codec.ControlBit`)."""
    clamped: BoolArray
    """Entries clamped to the drive's current limit."""
    applied: bool
    """False when the state forced 0 mA with the enable bit off (not ENABLED)."""
    _current_ma: IntArray | None
    _sent: list[int] | None


class CommandReport(_CommandReportSlots):
    """What :meth:`DriveClient.send_commands` put on the wire; arrays of shape (n,).

    Immutable, like a frozen dataclass; ``current_ma`` is made from the setpoints sent
    when first read. Fields (keyword or positional): ``cycle, current_ma, control,
    clamped, applied``.
    """

    __slots__ = ()

    def __new__(
        cls, cycle: int, current_ma: IntArray, control: int, clamped: BoolArray, applied: bool
    ) -> CommandReport:
        return _new_command_report(cycle, current_ma, None, control, clamped, applied)

    @staticmethod
    def from_sent(
        cycle: int, sent_ma: list[int], control: int, clamped: BoolArray, applied: bool
    ) -> CommandReport:
        """The report of the setpoints ``sent_ma`` [mA] (the list is the report's own)."""
        return _new_command_report(cycle, None, sent_ma, control, clamped, applied)

    @property
    def current_ma(self) -> IntArray:
        """Setpoints sent [mA]."""
        a = self._current_ma
        if a is None:
            a = np.array(self._sent, dtype=np.int64)
            _cr_current_ma(self, a)
        return a

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"cannot delete field {name!r}")

    def __reduce__(self) -> tuple[type[CommandReport], tuple[object, ...]]:
        return (
            type(self),
            (self.cycle, self.current_ma, self.control, self.clamped, self.applied),
        )

    def __repr__(self) -> str:
        return (
            f"CommandReport(cycle={self.cycle!r}, current_ma={self.current_ma!r},"
            f" control={self.control!r}, clamped={self.clamped!r}, applied={self.applied!r})"
        )


class _FeedbackSetBuilder(_FeedbackSetSlots):
    """A :class:`FeedbackSet` while its fields are set: the same slots, assignable."""

    __slots__ = ()


class _CommandReportBuilder(_CommandReportSlots):
    """A :class:`CommandReport` while its fields are set: the same slots, assignable."""

    __slots__ = ()


_new_object = object.__new__


def _new_feedback_set(
    cycle: int,
    t_sync_s: float,
    t_s: float,
    state: DriverState,
    degraded: bool,
    faults: tuple[DriveFault | BusError, ...],
    arrays: list[npt.NDArray[Any] | None],
    raw: RawFeedback | None,
) -> FeedbackSet:
    """A set with these fields: filled in as a builder (plain slot stores, no setter
    calls), then made a :class:`FeedbackSet` (same slots: ``__class__`` may change)."""
    fb = _new_object(_FeedbackSetBuilder)
    fb.cycle = cycle
    fb.t_sync_s = t_sync_s
    fb.t_s = t_s
    fb.state = state
    fb.degraded = degraded
    fb.faults = faults
    fb._arrays = arrays
    fb._raw = raw
    fb.__class__ = FeedbackSet  # type: ignore[assignment]
    return fb  # type: ignore[return-value]


def _new_command_report(
    cycle: int,
    current_ma: IntArray | None,
    sent: list[int] | None,
    control: int,
    clamped: BoolArray,
    applied: bool,
) -> CommandReport:
    """A report with these fields, built as :func:`_new_feedback_set` builds a set."""
    report = _new_object(_CommandReportBuilder)
    report.cycle = cycle
    report._current_ma = current_ma
    report._sent = sent
    report.control = control
    report.clamped = clamped
    report.applied = applied
    report.__class__ = CommandReport  # type: ignore[assignment]
    return report  # type: ignore[return-value]


_cr_current_ma = _CommandReportSlots.__dict__["_current_ma"].__set__
"""Sets a report's array of the setpoints when first read (the class refuses assignment)."""

__all__ = ["CYCLING_STATES", "CommandReport", "DriverState", "FeedbackSet", "RawFeedback"]
