"""The python-can edge both ends of the drives' bus use: the master and the emulator.

* :func:`open_bus` (``factory.py``): one factory for every python-can interface
  (``virtual``, SocketCAN, any other backend, python-can's own config).
* :class:`FastVirtualBus` (``virtual.py``): python-can's ``virtual`` bus with a cheap
  frame copy and a raw-frame lane between its ends; what ``open_bus`` gives for
  ``interface: virtual``. :func:`frame_sender` / :func:`frame_burst_sender` / :func:`frame_reader` /
  :func:`frame_drain` send and receive light frames (:data:`Frame`) on any bus, through that
  lane where there is one.
* receive filters named by direction (``filters.py``):
  :func:`drive_to_master_filters` (what the master hears) and
  :func:`master_to_drive_filters` (what the drives hear).
* the object-dictionary addresses both ends use (``od.py``).
* :func:`frame_age_s` (``timestamps.py``): how old a received frame is by python-can's
  receive time stamp.
* the bus across processes on one host without vcan (``tcp.py``, ``tcp_hub.py``, pure
  wire format in ``tcp_wire.py``): the python-can interface ``berthil-tcp`` and its hub.

Nothing here knows which end it serves: :mod:`berthil.driver` (master) and
:mod:`berthil.emulator` (device) import it, never each other.
"""

from __future__ import annotations

from berthil.bus.errors import BusError
from berthil.bus.factory import (
    BUS_LOAD_REFUSE_ABOVE,
    BUS_LOAD_WARN_ABOVE,
    FrameBurstSender,
    FrameDrain,
    FrameReader,
    FrameSender,
    Role,
    configured_bus_load,
    describe_bus,
    frame_burst_sender,
    frame_drain,
    frame_reader,
    frame_sender,
    one_by_one,
    open_bus,
    resolve_bus_kwargs,
)
from berthil.bus.filters import (
    drive_to_master_filters,
    drive_to_master_ids,
    master_to_drive_filters,
)
from berthil.bus.timestamps import frame_age_s
from berthil.bus.virtual import FastVirtualBus, Frame, FramesNotSent

__all__ = [
    "BUS_LOAD_REFUSE_ABOVE",
    "BUS_LOAD_WARN_ABOVE",
    "BusError",
    "FastVirtualBus",
    "Frame",
    "FrameBurstSender",
    "FrameDrain",
    "FrameReader",
    "FrameSender",
    "FramesNotSent",
    "Role",
    "configured_bus_load",
    "describe_bus",
    "drive_to_master_filters",
    "drive_to_master_ids",
    "frame_age_s",
    "frame_burst_sender",
    "frame_drain",
    "frame_reader",
    "frame_sender",
    "master_to_drive_filters",
    "one_by_one",
    "open_bus",
    "resolve_bus_kwargs",
]
