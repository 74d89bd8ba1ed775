"""The MuJoCo drive emulator: the device side of the BERT II arm, without the bus.

Importing this package is light (no MuJoCo, no numpy): the public names are loaded
from their modules on first use.

* :class:`ArmEmulator` (``emulator.py``): ``step_period(current_ma) -> SensorReadings``,
  ``truth()``, ``reset()``, ``time_s``, ``world``, bridge faults.
* :class:`ArmPlant` (``plant.py``): MuJoCo physics and the drives' current path.
* :class:`DriveSensors`, :class:`SensorReadings`, :class:`BridgeFault`,
  :class:`BridgeCalibration` (``sensors.py``, pure numpy).
* :class:`World` (``world.py``, pure): pushes, payloads, clamp, obstacles.
* :class:`GroundTruth` (``truth.py``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from berthil.emulator.errors import ControlPeriodError, EmulatorError, PlantDivergedError

if TYPE_CHECKING:  # type checkers see the real classes; at run time they load lazily
    from berthil.emulator.emulator import ArmEmulator
    from berthil.emulator.plant import ArmPlant
    from berthil.emulator.sensors import (
        BridgeCalibration,
        BridgeFault,
        DriveSensors,
        SensorReadings,
    )
    from berthil.emulator.truth import GroundTruth
    from berthil.emulator.world import World

_LAZY: dict[str, str] = {
    "ArmEmulator": "berthil.emulator.emulator",
    "ArmPlant": "berthil.emulator.plant",
    "BridgeCalibration": "berthil.emulator.sensors",
    "BridgeFault": "berthil.emulator.sensors",
    "DriveSensors": "berthil.emulator.sensors",
    "SensorReadings": "berthil.emulator.sensors",
    "GroundTruth": "berthil.emulator.truth",
    "World": "berthil.emulator.world",
}

__all__ = [
    "ArmEmulator",
    "ArmPlant",
    "BridgeCalibration",
    "BridgeFault",
    "ControlPeriodError",
    "DriveSensors",
    "EmulatorError",
    "GroundTruth",
    "PlantDivergedError",
    "SensorReadings",
    "World",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'berthil.emulator' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
