"""Object-dictionary addresses of ``drivers/bert2_drive.eds`` that both ends of the bus use.

Each is an ``(index, subindex)`` pair. The master (:mod:`berthil.driver`) reads
and writes them by SDO at bring-up; the emulated drives
(:mod:`berthil.emulator.node`) serve them from their live state. Pure constants.
"""

from __future__ import annotations

ObjectAddress = tuple[int, int]
"""An object-dictionary entry: (index, subindex)."""

OD_DEVICE_TYPE: ObjectAddress = (0x1000, 0)
OD_ERROR_REGISTER: ObjectAddress = (0x1001, 0)
OD_CONSUMER_HEARTBEAT: ObjectAddress = (0x1016, 1)
"""Consumer heartbeat time 1: bits 16-23 the producer's node id, bits 0-15 the time [ms]."""
OD_HEARTBEAT_PRODUCER_TIME_MS: ObjectAddress = (0x1017, 0)
OD_VENDOR_ID: ObjectAddress = (0x1018, 1)
OD_PRODUCT_CODE: ObjectAddress = (0x1018, 2)
OD_TPDO2_TRANSMISSION_TYPE: ObjectAddress = (0x1801, 2)
"""A TPDO2 every N-th SYNC (synchronous transmission type N, 1..240)."""
OD_CURRENT_SETPOINT_MA: ObjectAddress = (0x2030, 0)
"""Current mode setting value [mA] (mapped into RPDO1)."""
OD_POSITION_COUNTS: ObjectAddress = (0x2100, 0)
OD_VELOCITY_MRAD_S: ObjectAddress = (0x2101, 0)
OD_BRIDGE_COUNTS: ObjectAddress = (0x2102, 0)
OD_STATUS_BITS: ObjectAddress = (0x2103, 0)
OD_APPLIED_CURRENT_MA: ObjectAddress = (0x2106, 0)
OD_COMMAND_CONTROL: ObjectAddress = (0x2110, 0)
OD_COMMAND_ALIVE: ObjectAddress = (0x2111, 0)
OD_COMMAND_CRC: ObjectAddress = (0x2112, 0)
OD_ENCODER_RESOLUTION: ObjectAddress = (0x2200, 0)
OD_COMMAND_WATCHDOG_TIME_MS: ObjectAddress = (0x2201, 0)
OD_CURRENT_LIMIT_MA: ObjectAddress = (0x2202, 0)
OD_STATUSWORD: ObjectAddress = (0x6041, 0)

RPDO1_OBJECTS: frozenset[ObjectAddress] = frozenset(
    {OD_CURRENT_SETPOINT_MA, OD_COMMAND_CONTROL, OD_COMMAND_ALIVE, OD_COMMAND_CRC}
)
"""Objects written by RPDO1 only (an SDO write to them is refused)."""

__all__ = [
    "OD_APPLIED_CURRENT_MA",
    "OD_BRIDGE_COUNTS",
    "OD_COMMAND_ALIVE",
    "OD_COMMAND_CONTROL",
    "OD_COMMAND_CRC",
    "OD_COMMAND_WATCHDOG_TIME_MS",
    "OD_CONSUMER_HEARTBEAT",
    "OD_CURRENT_LIMIT_MA",
    "OD_CURRENT_SETPOINT_MA",
    "OD_DEVICE_TYPE",
    "OD_ENCODER_RESOLUTION",
    "OD_ERROR_REGISTER",
    "OD_HEARTBEAT_PRODUCER_TIME_MS",
    "OD_POSITION_COUNTS",
    "OD_PRODUCT_CODE",
    "OD_STATUSWORD",
    "OD_STATUS_BITS",
    "OD_TPDO2_TRANSMISSION_TYPE",
    "OD_VELOCITY_MRAD_S",
    "OD_VENDOR_ID",
    "RPDO1_OBJECTS",
    "ObjectAddress",
]
