"""What the drive client hands out: its states, one cycle's feedback, what a command sent.

Pure data (numpy arrays, no bus). :class:`FeedbackSet` is the one thing the
controller and the calibration see of the drives, once per cycle.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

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


@dataclass(frozen=True, slots=True)
class FeedbackSet:
    """One cycle's feedback from all drives; arrays have shape (n,) in joint order.

    A drive whose TPDO1 did not arrive (valid) in this cycle keeps its last
    values (``fresh[i]`` False, "held") and the set is ``degraded``.
    """

    cycle: int
    """Index of the cycle, +1 per SYNC."""
    t_sync_s: float
    """Clock time the SYNC was sent [s]."""
    t_s: float
    """Clock time the set was collected [s]."""
    state: DriverState
    """Client state after this collect."""
    q_rad: FloatArray
    """Joint positions [rad]."""
    v_rad_s: FloatArray
    """Joint velocities [rad/s]."""
    bridge_counts: IntArray
    """Raw strain-gauge bridge readings [ADC counts] (not torques: calibrate first)."""
    applied_current_ma: IntArray
    """Current applied by each drive, from its last TPDO2 [mA]."""
    statusword: IntArray
    """CiA 402 statusword, from the last TPDO2."""
    status: IntArray
    """TPDO1 status bits, see :class:`~berthil.protocol.codec.StatusBit`."""
    operation_enabled: BoolArray
    drive_fault: BoolArray
    """TPDO1 fault bit, or a fault the client latched for that drive."""
    current_limit_active: BoolArray
    watchdog_expired: BoolArray
    fresh: BoolArray
    """A valid TPDO1 arrived in this cycle."""
    slow_fresh: BoolArray
    """A valid TPDO2 arrived in this cycle."""
    age_s: FloatArray
    """Age of each drive's last valid TPDO1 at ``t_s`` [s] (NaN before the first)."""
    degraded: bool
    """At least one drive's feedback is held."""
    faults: tuple[DriveFault | BusError, ...]
    """Latched faults (empty unless ``state`` is FAULT)."""

    @property
    def held(self) -> BoolArray:
        """Drives whose values were held from an earlier cycle."""
        return ~self.fresh

    @property
    def ok(self) -> bool:
        """Enabled, no fault, every drive fresh: the controller may act on this set."""
        return self.state is DriverState.ENABLED and not self.degraded


@dataclass(frozen=True, slots=True)
class CommandReport:
    """What :meth:`DriveClient.send_commands` put on the wire; arrays of shape (n,)."""

    cycle: int
    current_ma: IntArray
    """Setpoints sent [mA]."""
    control: int
    """Control bits sent to every drive (:class:`~berthil.protocol.codec.ControlBit`)."""
    clamped: BoolArray
    """Entries clamped to the drive's current limit."""
    applied: bool
    """False when the state forced 0 mA with the enable bit off (not ENABLED)."""


__all__ = ["CYCLING_STATES", "CommandReport", "DriverState", "FeedbackSet"]
