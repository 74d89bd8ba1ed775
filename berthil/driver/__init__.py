"""The CAN driver layer, master side: the drive client, its feedback, health, errors.

Edge package (imports python-can, canopen, numpy). Most callers run the arm through
a session (:mod:`berthil.session`); the client alone, in real time::

    from berthil.config import load_config
    from berthil.driver import DriveClient

    cfg = load_config()
    with DriveClient.from_config(cfg) as client:
        fb = client.bring_up()                  # NMT, SDO checks, start, enable
        while running:
            client.send_commands(current_ma)    # for the cycle just read, shape (n,) [mA]
            clock.sleep_until(t_next)
            client.sync()
            fb = client.collect()               # FeedbackSet, arrays in joint order
        # shutdown(): stop() (0 mA, enable off), NMT pre-operational, bus released

Modules: ``types`` (DriverState, FeedbackSet, CommandReport), ``client`` (the
state machine and the cycle), ``receive`` (the one reader of the bus), ``bringup``
(NMT/SDO through canopen), ``judge`` (fault judging, pure), ``health``, ``errors``,
``rawmaster`` (a bare master for scripts and tests). The bus itself (factory,
filters, virtual bus) is :mod:`berthil.bus`, re-exported here for convenience.
"""

from __future__ import annotations

from berthil.bus import (
    describe_bus,
    drive_to_master_filters,
    master_to_drive_filters,
    open_bus,
    resolve_bus_kwargs,
)
from berthil.driver.client import DriveClient
from berthil.driver.errors import (
    BootTimeout,
    BusError,
    CommandError,
    DeviceMismatch,
    DriveFault,
    DriverError,
    EnableTimeout,
    Fault,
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
from berthil.driver.receive import FrameTap, IdleHook
from berthil.driver.types import CYCLING_STATES, CommandReport, DriverState, FeedbackSet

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
    "Fault",
    "FaultReason",
    "FeedbackSet",
    "FrameTap",
    "HealthMonitor",
    "HealthSnapshot",
    "IdleHook",
    "RejectReason",
    "SdoError",
    "StateError",
    "describe_bus",
    "drive_to_master_filters",
    "master_to_drive_filters",
    "open_bus",
    "resolve_bus_kwargs",
]
