"""The CAN driver layer, master side: bus factory, drive client, health, errors.

Edge package (imports python-can, canopen, numpy). Typical use::

    from berthil.config import load_config
    from berthil.driver import DriveClient

    cfg = load_config()
    with DriveClient.from_config(cfg) as client:
        client.bring_up()                       # NMT, SDO checks, start, enable
        while running:
            clock.sleep_until(t_next)
            client.sync()
            fb = client.collect()               # FeedbackSet, arrays in joint order
            client.send_commands(current_ma)    # shape (n,) [mA]
        # shutdown(): stop() (0 mA, enable off), NMT pre-operational, bus released

The emulator's drive side opens its end of the bus with
``open_bus(cfg.bus, role="drive")`` (filters for NMT, SYNC, RPDO1, SDO requests).
"""

from __future__ import annotations

from berthil.driver.bus import (
    describe_bus,
    drive_filters,
    master_filters,
    open_bus,
    resolve_bus_kwargs,
)
from berthil.driver.client import (
    CYCLING_STATES,
    CommandReport,
    DriveClient,
    DriverState,
    FeedbackSet,
)
from berthil.driver.errors import (
    BootTimeout,
    BusError,
    CommandError,
    DeviceMismatch,
    DriveFault,
    DriverError,
    EnableTimeout,
    FaultReason,
    SdoError,
    StateError,
)
from berthil.driver.health import (
    DriveHealthSnapshot,
    HealthMonitor,
    HealthSnapshot,
    RejectReason,
)

__all__ = [
    "CYCLING_STATES",
    "BootTimeout",
    "BusError",
    "CommandError",
    "CommandReport",
    "DeviceMismatch",
    "DriveClient",
    "DriveFault",
    "DriveHealthSnapshot",
    "DriverError",
    "DriverState",
    "EnableTimeout",
    "FaultReason",
    "FeedbackSet",
    "HealthMonitor",
    "HealthSnapshot",
    "RejectReason",
    "SdoError",
    "StateError",
    "describe_bus",
    "drive_filters",
    "master_filters",
    "open_bus",
    "resolve_bus_kwargs",
]
