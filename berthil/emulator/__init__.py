"""The MuJoCo drive emulator: the device side of the BERT II arm, without the bus.

Importing this package is light (no MuJoCo, no numpy): the public names are loaded
from their modules on first use.

The physics (no bus):

* :class:`ArmSimulation` (``simulation.py``): ``step_period(current_ma) ->
  SensorReadings``, ``truth()``, ``reset()``, ``time_s``, ``world``, bridge faults.
* :class:`ArmPlant` (``plant.py``): MuJoCo physics and the drives' current path.
* :class:`DriveSensors`, :class:`SensorReadings`, :class:`BridgeFault`,
  :class:`BridgeCalibration` (``sensors.py``, pure numpy).
* :class:`World` (``world.py``, pure): pushes, payloads, clamp, obstacles.
* :class:`GroundTruth` (``truth.py``).

The drives on the bus (CANopen on python-can), around an :class:`ArmSimulation`:

* :class:`EmulatedArm` (``runner.py``): the emulated arm on a bus, in a thread or
  pumped; lock-step or real time; ``arm.simulation`` is its physics.
* :class:`BusNode` (``node.py``): drives, SDO servers, physics per SYNC; no bus, no thread.
* :class:`EmulatedDrive`, :class:`DriveSdoParams` (``drive.py``, pure): NMT, heartbeat,
  the enable transition (:class:`PowerState`), watchdog, status, EMCY of one drive; its
  SDO-writable parameters (not the drive model of :class:`berthil.drives.JointDriveParams`).

Nothing here imports the master side (:mod:`berthil.driver`); both ends share
:mod:`berthil.protocol` and :mod:`berthil.bus`.
* :class:`FaultInjector` (``faults.py``, pure): frame faults, timed faults, babbler.
* :class:`TruthPublisher`, :class:`TruthQueue` (``publish.py``): ground-truth channel.
* :class:`~berthil.emulator.plugin.BerthilBus` (``plugin.py``): the python-can interface
  ``berthil``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from berthil.emulator.errors import (
    ControlPeriodError,
    EmulatorError,
    EmulatorStoppedError,
    PlantDivergedError,
)

if TYPE_CHECKING:  # type checkers see the real classes; at run time they load lazily
    from berthil.emulator.drive import DriveSdoParams, EmulatedDrive, PowerState
    from berthil.emulator.faults import FaultInjector
    from berthil.emulator.node import BusNode
    from berthil.emulator.plant import ArmPlant
    from berthil.emulator.publish import TruthPublisher, TruthQueue
    from berthil.emulator.runner import EmulatedArm, EmulatorBusError
    from berthil.emulator.sensors import (
        BridgeCalibration,
        BridgeFault,
        DriveSensors,
        SensorReadings,
    )
    from berthil.emulator.simulation import ArmSimulation
    from berthil.emulator.truth import GroundTruth
    from berthil.emulator.world import World

_LAZY: dict[str, str] = {
    "ArmSimulation": "berthil.emulator.simulation",
    "BusNode": "berthil.emulator.node",
    "DriveSdoParams": "berthil.emulator.drive",
    "EmulatedArm": "berthil.emulator.runner",
    "EmulatedDrive": "berthil.emulator.drive",
    "PowerState": "berthil.emulator.drive",
    "EmulatorBusError": "berthil.emulator.runner",
    "FaultInjector": "berthil.emulator.faults",
    "TruthPublisher": "berthil.emulator.publish",
    "TruthQueue": "berthil.emulator.publish",
    "ArmPlant": "berthil.emulator.plant",
    "BridgeCalibration": "berthil.emulator.sensors",
    "BridgeFault": "berthil.emulator.sensors",
    "DriveSensors": "berthil.emulator.sensors",
    "SensorReadings": "berthil.emulator.sensors",
    "GroundTruth": "berthil.emulator.truth",
    "World": "berthil.emulator.world",
}

__all__ = [
    "ArmPlant",
    "ArmSimulation",
    "BridgeCalibration",
    "BridgeFault",
    "BusNode",
    "ControlPeriodError",
    "DriveSdoParams",
    "DriveSensors",
    "EmulatedArm",
    "EmulatedDrive",
    "EmulatorBusError",
    "EmulatorError",
    "EmulatorStoppedError",
    "FaultInjector",
    "GroundTruth",
    "PlantDivergedError",
    "PowerState",
    "SensorReadings",
    "TruthPublisher",
    "TruthQueue",
    "World",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'berthil.emulator' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
