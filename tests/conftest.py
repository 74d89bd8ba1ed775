"""Fixtures for every test: no test may leak a CAN bus or an emulator thread."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import can.interfaces.virtual
import pytest

from berthil.bus.tcp import open_tcp_buses


def _open_virtual_buses() -> dict[str, int]:
    with can.interfaces.virtual.channels_lock:
        return {name: len(queues) for name, queues in can.interfaces.virtual.channels.items()}


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail a test that leaves a python-can virtual or berthil-tcp bus open, or an emulator or
    TCP hub thread running."""
    before = _open_virtual_buses()
    yield
    after = _open_virtual_buses()
    leaked = {name: n - before.get(name, 0) for name, n in after.items() if n > before.get(name, 0)}
    assert not leaked, f"virtual bus(es) left open, per channel: {leaked}"
    tcp = [bus.channel_info for bus in open_tcp_buses()]
    assert not tcp, f"berthil-tcp bus(es) left open: {tcp}"
    threads = [
        t.name
        for t in threading.enumerate()
        if t.name.startswith(("berthil-emulator", "berthil-tcp-hub"))
    ]
    assert not threads, f"emulator or hub thread(s) still running: {threads}"
