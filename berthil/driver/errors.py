"""Typed errors of the drive client; each carries the node, channel or object concerned.

All derive from :class:`DriverError`, itself a :class:`~berthil.errors.BerthilError`,
except :class:`~berthil.bus.errors.BusError`, the bus layer's own error (re-exported
here). The faults a running client detects (lost feedback, lost heartbeat, EMCY, a
drive that reports a fault or drops out of operation, a bus error) are
:class:`DriveFault` or :class:`BusError` instances: the client latches them,
stops the arm and returns them in every :class:`~berthil.driver.FeedbackSet`
until :meth:`~berthil.driver.DriveClient.reenable` clears them.
"""

from __future__ import annotations

from enum import Enum

from berthil.bus.errors import BusError
from berthil.errors import BerthilError


class DriverError(BerthilError):
    """Root of the drive client's errors."""


class StateError(DriverError):
    """An operation was asked for in a client state that does not allow it.

    Attributes:
        operation: the method that was called.
        state: the client state's name at the time.
    """

    def __init__(self, operation: str, state: str, hint: str = "") -> None:
        self.operation = operation
        self.state = state
        super().__init__(
            f"{operation}() is not allowed in state {state}" + (f": {hint}" if hint else "")
        )


class SdoError(DriverError):
    """An SDO transfer during bring-up timed out or was aborted by the drive.

    Attributes:
        node_id: the drive.
        index: object index.
        subindex: object sub-index.
        reason: the canopen error's text (abort code and meaning, or timeout).
    """

    def __init__(self, node_id: int, index: int, subindex: int, reason: str) -> None:
        self.node_id = node_id
        self.index = index
        self.subindex = subindex
        self.reason = reason
        super().__init__(f"[node {node_id}] SDO 0x{index:04X}:{subindex:02X}: {reason}")


class DeviceMismatch(DriverError):
    """A drive's identity or a value read back does not match what the master expects.

    Attributes:
        node_id: the drive.
        what: the object, e.g. ``"0x1018:01 vendor id"``.
        expected: the value expected (from the EDS or just written).
        actual: the value the drive reported.
    """

    def __init__(self, node_id: int, what: str, expected: int, actual: int) -> None:
        self.node_id = node_id
        self.what = what
        self.expected = expected
        self.actual = actual
        super().__init__(
            f"[node {node_id}] {what}: expected 0x{expected:X} ({expected}), "
            f"drive reports 0x{actual:X} ({actual})"
        )


class BootTimeout(DriverError):
    """Drives sent no boot-up heartbeat after NMT reset communication.

    Attributes:
        node_ids: the drives that stayed silent.
        timeout_s: how long the client waited [s].
    """

    def __init__(self, node_ids: tuple[int, ...], timeout_s: float) -> None:
        self.node_ids = node_ids
        self.timeout_s = timeout_s
        super().__init__(
            f"no boot-up from node(s) {', '.join(map(str, node_ids))} within {timeout_s:g} s"
            " after NMT reset communication"
        )


class EnableTimeout(DriverError):
    """Drives did not report "operation enabled" within the enable timeout.

    Attributes:
        node_ids: the drives still not enabled.
        timeout_s: the enable timeout [s].
        detail: per drive, what the last feedback said.
    """

    def __init__(self, node_ids: tuple[int, ...], timeout_s: float, detail: str) -> None:
        self.node_ids = node_ids
        self.timeout_s = timeout_s
        self.detail = detail
        super().__init__(
            f"node(s) {', '.join(map(str, node_ids))} not operation enabled within"
            f" {timeout_s:g} s: {detail}"
        )


class CommandError(DriverError):
    """A current command cannot be sent as given (not a finite real array of shape (n,)).

    The client has commanded 0 mA to every drive for the cycle instead.

    Attributes:
        node_ids: the drives whose entries were bad (empty for a shape error).
        values: the offending values, in the order of ``node_ids`` (empty when the command
            as a whole is refused: shape, type).
        reason: what was wrong.
    """

    def __init__(self, node_ids: tuple[int, ...], values: tuple[float, ...], reason: str) -> None:
        self.node_ids = node_ids
        self.values = values
        self.reason = reason
        where = f"[node(s) {', '.join(map(str, node_ids))}] " if node_ids else ""
        shown = f" {list(values)!r}" if values else ""
        super().__init__(f"{where}current command{shown}: {reason}; 0 mA sent to every drive")


class FaultReason(Enum):
    """Why the client latched a drive fault."""

    FEEDBACK_LOST = "feedback_lost"
    """No valid TPDO1 for more than ``driver.max_missed_cycles`` consecutive cycles."""
    HEARTBEAT_LOST = "heartbeat_lost"
    """No heartbeat within ``bus.heartbeat_consumer_time_ms``."""
    NMT_STATE = "nmt_state"
    """The heartbeat shows the drive rebooted or left the operational state."""
    EMERGENCY = "emergency"
    """The drive sent an EMCY with a non-zero error code."""
    DRIVE_FAULT = "drive_fault"
    """TPDO1 reports the drive's fault bit."""
    DISABLED = "disabled"
    """The drive reported "operation enabled" off while the arm was enabled (its watchdog,
    or a drive that reset: it comes back switch-on disabled and stays off)."""
    SLOW_FEEDBACK_LOST = "slow_feedback_lost"
    """More than ``driver.max_missed_slow`` consecutive TPDO2 due did not arrive (e.g. a
    drive reset to its default TPDO2 rate)."""
    CURRENT_MISMATCH = "current_mismatch"
    """The applied current (TPDO2) is not what the master commanded (e.g. a forged command
    the drive took instead of the master's)."""


class DriveFault(DriverError):
    """A drive failed while the client was running; the client stopped the arm.

    Attributes:
        node_id: the drive.
        reason: a :class:`FaultReason`.
        error_code: the EMCY error code (``reason`` EMERGENCY), else ``None``.
        detail: the numbers behind the verdict (ages, counts, states).
        t_s: clock time the client detected it [s].
    """

    def __init__(
        self,
        node_id: int,
        reason: FaultReason,
        detail: str,
        *,
        error_code: int | None = None,
        t_s: float = float("nan"),
    ) -> None:
        self.node_id = node_id
        self.reason = reason
        self.error_code = error_code
        self.detail = detail
        self.t_s = t_s
        code = f" 0x{error_code:04X}" if error_code is not None else ""
        super().__init__(f"[node {node_id}] drive fault {reason.value}{code}: {detail}")


Fault = DriveFault | BusError
"""What the client latches while cycling: a drive's fault or the bus's."""

__all__ = [
    "BootTimeout",
    "BusError",
    "CommandError",
    "DeviceMismatch",
    "DriveFault",
    "DriverError",
    "EnableTimeout",
    "Fault",
    "FaultReason",
    "SdoError",
    "StateError",
]
