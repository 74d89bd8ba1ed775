"""Bring-up of the drives: canopen's SDO client on the client's own reader, and the checks.

canopen does the SDO protocol (expedited and segmented transfers, aborts) against
``drivers/bert2_drive.eds``. It is used **without** its notifier thread: the
network is never ``connect()``-ed. Frames it sends go through the drive client's
send path (:class:`MasterNetwork`), SDO responses reach it from the client's
receive path (``network.notify``), and its wait for a response
(:class:`PolledSdoClient`) reads the bus in the caller's thread until the
response is in or the SDO timeout passes. So SDO works in every mode and
between any two cycles, lock-step included (there the wait runs the
in-process emulator instead of sleeping).

:func:`configure_drive` is the check-and-write sequence of one drive.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import canopen
from canopen.sdo import SdoClient
from canopen.sdo.exceptions import SdoCommunicationError

from berthil.bus.od import (
    OD_COMMAND_WATCHDOG_TIME_MS,
    OD_CURRENT_LIMIT_MA,
    OD_DEVICE_TYPE,
    OD_HEARTBEAT_PRODUCER_TIME_MS,
    OD_PRODUCT_CODE,
    OD_TPDO2_TRANSMISSION_TYPE,
    OD_VENDOR_ID,
    ObjectAddress,
)
from berthil.driver.errors import DeviceMismatch
from berthil.errors import ConfigError

WaitFn = Callable[[Callable[[], bool], float], bool]
"""``wait(done, deadline_s)``: read the bus until ``done()`` or the real-time deadline."""
SendFn = Callable[[int, bytes], None]
"""Puts one frame on the bus (raises :class:`~berthil.bus.errors.BusError`)."""

IDENTITY_OBJECTS: tuple[tuple[ObjectAddress, str], ...] = (
    (OD_DEVICE_TYPE, "0x1000 device type"),
    (OD_VENDOR_ID, "0x1018:01 vendor id"),
    (OD_PRODUCT_CODE, "0x1018:02 product code"),
)
"""Read at bring-up and compared with the EDS defaults."""
BRING_UP_OBJECTS: tuple[ObjectAddress, ...] = (
    *(address for address, _ in IDENTITY_OBJECTS),
    OD_HEARTBEAT_PRODUCER_TIME_MS,
    OD_TPDO2_TRANSMISSION_TYPE,
    OD_COMMAND_WATCHDOG_TIME_MS,
    OD_CURRENT_LIMIT_MA,
)
"""Every object the bring-up reads or writes; the EDS must have them all."""


SDO_RESPONSE_QUEUE_LIMIT = 8
"""SDO responses kept while no transfer waits for them (canopen's queue is unbounded and
drained only when the next request starts): a flood of forged or stray responses costs no
memory."""


class PolledSdoClient(SdoClient):
    """canopen's SDO client whose response wait reads the bus in the caller's thread."""

    def __init__(self, rx_cobid: int, tx_cobid: int, od: Any, wait: WaitFn) -> None:
        super().__init__(rx_cobid, tx_cobid, od)
        self._wait = wait

    def on_response(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """Queue a response, at most :data:`SDO_RESPONSE_QUEUE_LIMIT` (the rest is dropped)."""
        if self.responses.qsize() < SDO_RESPONSE_QUEUE_LIMIT:
            self.responses.put(bytes(data))

    def read_response(self) -> bytes:
        """Read the bus until a response is queued or ``RESPONSE_TIMEOUT`` (real time) passes.

        Raises:
            SdoCommunicationError: no response in time; SdoAbortedError: the drive aborted.
        """
        if self.responses.empty():
            deadline = time.perf_counter() + self.RESPONSE_TIMEOUT
            if not self._wait(lambda: not self.responses.empty(), deadline):
                raise SdoCommunicationError("No SDO response received")
        response: bytes = super().read_response()  # queued: returns at once
        return response


class MasterNode(canopen.RemoteNode):
    """A drive as canopen's master side sees it, with a :class:`PolledSdoClient`."""

    def __init__(self, node_id: int, eds_path: Path, wait: WaitFn, sdo_timeout_s: float) -> None:
        self._wait = wait  # add_sdo runs inside RemoteNode.__init__
        super().__init__(node_id, str(eds_path))
        self.sdo.RESPONSE_TIMEOUT = sdo_timeout_s

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> SdoClient:
        client = PolledSdoClient(rx_cobid, tx_cobid, self.object_dictionary, self._wait)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


class MasterNetwork(canopen.Network):
    """A canopen network that sends through the drive client and has no notifier."""

    def __init__(self, bus: Any, send: SendFn) -> None:
        super().__init__(bus)
        self._send = send

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        if remote:
            raise ValueError("the drive client sends no remote frames")
        self._send(can_id, bytes(data))

    def send_periodic(self, *args: Any, **kwargs: Any) -> Any:
        raise NotImplementedError("the drive client sends no periodic frames through canopen")


def check_eds(eds_path: Path) -> None:
    """The EDS exists and has every object the bring-up needs.

    Raises:
        ConfigError: naming ``driver.eds_path`` and the missing object.
    """
    if not eds_path.is_file():
        raise ConfigError("driver", "driver.eds_path", f"no such file: {eds_path}")
    od = canopen.import_od(str(eds_path), node_id=1)
    for index, sub in BRING_UP_OBJECTS:
        if od.get_variable(index, sub) is None:
            raise ConfigError(
                str(eds_path),
                "driver.eds_path",
                f"object 0x{index:04X}:{sub:02X} needed for the bring-up is missing",
            )


def configure_drive(
    node_id: int,
    od: Any,
    writes: tuple[tuple[ObjectAddress, int, str], ...],
    read: Callable[[int, int, int], int],
    write: Callable[[int, int, int, int], None],
) -> None:
    """Check a drive's identity against ``od`` (its EDS), then write and read back ``writes``.

    Args:
        node_id: the drive.
        od: its canopen object dictionary (identity defaults).
        writes: ``(address, value, what)`` to write, in order.
        read: ``read(node_id, index, sub)`` by SDO.
        write: ``write(node_id, index, sub, value)`` by SDO.

    Raises:
        DeviceMismatch: identity or a read-back value differs (the SDO errors of
            ``read`` / ``write`` pass through).
    """
    for (index, sub), what in IDENTITY_OBJECTS:
        entry: Any = od.get_variable(index, sub)  # present: check_eds
        expected = int(entry.default)
        actual = read(node_id, index, sub)
        if actual != expected:
            raise DeviceMismatch(node_id, what, expected, actual)
    for (index, sub), value, what in writes:
        write(node_id, index, sub, value)
        actual = read(node_id, index, sub)
        if actual != value:
            raise DeviceMismatch(node_id, f"{what} read back", value, actual)


__all__ = [
    "BRING_UP_OBJECTS",
    "IDENTITY_OBJECTS",
    "MasterNetwork",
    "MasterNode",
    "PolledSdoClient",
    "check_eds",
    "configure_drive",
]
