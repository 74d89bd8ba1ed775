"""A third-party CANopen master (the ``canopen`` library, EDS-driven) against the emulator.

canopen's ``Network`` + ``RemoteNode(drivers/bert2_drive.eds)`` drive NMT, read the
identity over SDO, write parameters that must take effect, and decode the PDOs with
the mapping read from the EDS; the decoded values must be the emulator's readings.
"""

from __future__ import annotations

import contextlib
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from berthil.config import load_config
from berthil.driver.rawmaster import RawMaster
from berthil.emulator.runner import EmulatedArm
from berthil.paths import DRIVERS_DIR
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    POSITION_COUNTS_MIN,
    VELOCITY_MRAD_S_MIN,
    NmtState,
    StatusBit,
)

EDS = str(DRIVERS_DIR / "bert2_drive.eds")
NODES = (1, 2, 3, 4)
ENABLE = CONTROL_ENABLE_OPERATION  # keeps an enabled drive enabled (enable_all() enables)
# TPDO1 mapped objects -> emulator reading (drivers/bert2_drive.eds, 0x1A00)
FAST_OBJECTS = {0x2100: "position_counts", 0x2101: "velocity_mrad_s", 0x2102: "bridge_counts"}
NARROW_MIN = {0x2100: (POSITION_COUNTS_MIN, 18), 0x2101: (VELOCITY_MRAD_S_MIN, 14)}


def wait_until(predicate: Callable[[], bool], timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.002)


class Rig:
    def __init__(self, arm: EmulatedArm, network: canopen.Network, channel: str) -> None:
        self.arm = arm
        self.network = network
        self.channel = channel
        self.nodes: dict[int, Any] = {}
        self.heartbeats: dict[int, list[int]] = {n: [] for n in NODES}
        self.pdos: list[tuple[int, dict[int, int]]] = []
        self._lock = threading.Lock()
        for n in NODES:
            node = canopen.RemoteNode(n, EDS)
            node.sdo.RESPONSE_TIMEOUT = 0.3
            network.add_node(node)
            node.nmt.add_heartbeat_callback(self.heartbeats[n].append)
            self.nodes[n] = node

    def read_pdo_config(self) -> None:
        """The PDO communication and mapping parameters, from the EDS (no SDO)."""
        for node in self.nodes.values():
            node.tpdo.read(from_od=True)
            for pdo in (node.tpdo[1], node.tpdo[2]):
                pdo.add_callback(self._on_pdo)

    def _on_pdo(self, pdo: Any) -> None:
        with self._lock:
            self.pdos.append((pdo.cob_id, {var.index: var.raw for var in pdo}))

    def syncs(self, count: int, answers: int | None = 4) -> list[tuple[int, dict[int, int]]]:
        """Send SYNCs one by one, each after the previous one's ``answers`` TPDO1s arrived."""
        with self._lock:
            self.pdos.clear()
        for k in range(1, count + 1):
            self.network.sync.transmit()
            if answers:
                self.wait_fast(answers * k)
            else:
                self.arm_settle()
        with self._lock:
            return list(self.pdos)

    def fast_count(self) -> int:
        """TPDO1 frames received since the last :meth:`syncs` began."""
        with self._lock:
            return sum(cob_id < 0x280 for cob_id, _ in self.pdos)

    def wait_fast(self, count: int) -> None:
        wait_until(lambda: self.fast_count() >= count)

    def arm_settle(self) -> None:
        """Until the emulator thread has handled every frame sent so far."""
        bus = self.arm.bus
        assert bus is not None
        queue = bus.queue  # type: ignore[attr-defined]
        for _ in range(2):  # a frame taken off the queue is handled under the arm's lock
            wait_until(lambda: queue.empty())
            time.sleep(0.001)
            with self.arm.locked():
                pass


@contextlib.contextmanager
def make_rig(*overrides: str) -> Iterator[Rig]:
    ch = f"emuco{uuid.uuid4().hex[:10]}"
    cfg = load_config(overrides=[f"bus.channel={ch}", *overrides])
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # disconnect() waits for one notifier cycle
    network.connect(interface="virtual", channel=ch)
    arm = EmulatedArm(cfg)  # lock-step: a SYNC from canopen advances the physics
    try:
        rig = Rig(arm, network, ch)
        arm.start()
        yield rig
    finally:
        arm.close()
        network.disconnect()


def test_canopen_master_boots_identifies_starts_and_decodes_the_pdos_by_the_eds() -> None:
    with make_rig("bus.control_rate_hz=500") as rig:
        wait_until(lambda: all(rig.heartbeats[n] == [0] for n in NODES))  # power-on boot-up
        rig.network.nmt.send_command(0x82)  # broadcast reset communication
        wait_until(lambda: all(rig.heartbeats[n] == [0, 0] for n in NODES))
        for n, node in rig.nodes.items():
            assert node.sdo[0x1000].raw == 0
            assert node.sdo[0x1018][1].raw == 0x42455254
            assert node.sdo[0x1018][2].raw == 2
            assert node.sdo[0x1018][3].raw == 0x00010000
            assert node.sdo[0x1008].raw == "BERT II joint drive"  # segmented upload
            assert node.sdo[0x1200][1].raw == 0x600 + n
            assert node.sdo[0x1801][2].raw == 50
            node.sdo[0x1801][2].raw = 2  # TPDO2 every 2nd SYNC
        rig.read_pdo_config()
        assert [rig.nodes[1].tpdo[i].cob_id for i in (1, 2)] == [0x181, 0x281]
        for node in rig.nodes.values():
            node.nmt.state = "OPERATIONAL"  # node-addressed NMT start
        wait_until(lambda: all(rig.arm.status(n).nmt_state == NmtState.OPERATIONAL for n in NODES))
        pdos = rig.syncs(1)
        readings = rig.arm.readings()
        fast = {cob_id: values for cob_id, values in pdos if cob_id < 0x200}
        assert sorted(fast) == [0x181, 0x182, 0x183, 0x184]
        for i, n in enumerate(NODES):
            values = fast[0x180 + n]
            for index, field in FAST_OBJECTS.items():
                expected = int(getattr(readings, field)[i])
                got = values[index]
                if index in NARROW_MIN and expected == NARROW_MIN[index][0]:
                    # canopen 2.4 quirk (drivers/README.md): the most negative value of a
                    # narrow signed field reads back positive
                    assert got in (expected, expected + (1 << NARROW_MIN[index][1]))
                else:
                    assert got == expected, (n, hex(index))
            assert values[0x2103] == 0  # status bits: not enabled
            assert values[0x2104] == 0  # first TPDO1 after start: alive counter 0
        rig.syncs(1)
        wait_until(lambda: sum(c >= 0x280 for c, _ in rig.pdos) == 4)
        slow = {cob_id: values for cob_id, values in rig.pdos if cob_id >= 0x280}
        assert sorted(slow) == [0x281, 0x282, 0x283, 0x284]
        for n in NODES:
            assert (
                slow[0x280 + n][0x6041] == rig.arm.status(n).statusword == 0x0040
            )  # switch on disabled
            assert slow[0x280 + n][0x2106] == 0


def test_sdo_writes_take_effect_and_bad_writes_are_aborted() -> None:
    with make_rig("bus.control_rate_hz=500", "bus.accept_overload=true") as rig:
        master = RawMaster(channel=rig.channel)
        try:
            node1 = rig.nodes[1]
            node1.sdo[0x2202].raw = 1000  # current limit [mA]
            node1.sdo[0x2201].raw = 5  # command watchdog [ms]
            node1.sdo[0x1017].raw = 10  # heartbeat producer [ms]
            assert (node1.sdo[0x2202].raw, node1.sdo[0x2201].raw, node1.sdo[0x1017].raw) == (
                1000,
                5,
                10,
            )
            aborts = {
                (0x2202, 0, 4000): 0x06090031,  # above HighLimit
                (0x2201, 0, 0): 0x06090032,  # below LowLimit
                (0x1801, 2, 0): 0x06090030,  # only synchronous types 1..240
                (0x1800, 1, 0x1FF): 0x08000022,  # fixed COB-ID
                (0x2030, 0, 100): 0x08000022,  # the setpoint comes by RPDO1 only
                (0x1018, 1, 1): 0x06010002,  # read only
            }
            for (index, sub, value), code in aborts.items():
                var = node1.sdo[index] if sub == 0 else node1.sdo[index][sub]
                with pytest.raises(SdoAbortedError) as err:
                    var.raw = value
                assert err.value.code == code, hex(index)
            node1.sdo[0x1800][1].raw = 0x181  # writing the value it holds is fine
            rig.read_pdo_config()
            for node in rig.nodes.values():
                node.nmt.state = "OPERATIONAL"
            rig.arm_settle()
            # heartbeat every 10 ms = 5 SYNCs at 500 Hz (lock-step); others every 50.
            # SYNC k is handled at drive time (k - 1) x 2 ms: 51 SYNCs reach 100 ms.
            rig.heartbeats[1].clear()
            rig.heartbeats[2].clear()
            rig.syncs(51)
            # (canopen's notifier thread hands the heartbeats over: wait for it)
            wait_until(lambda: len(rig.heartbeats[1]) >= 10 and len(rig.heartbeats[2]) >= 1)
            assert len(rig.heartbeats[1]) == 10
            assert set(rig.heartbeats[1]) == {NmtState.OPERATIONAL}
            assert len(rig.heartbeats[2]) == 1
            # current limit: 2000 mA asked, 1000 mA applied, limit bit set
            master.enable_all([2000, 0, 0, 0])
            rig.arm_settle()
            pdos = rig.syncs(1)
            assert rig.arm.truth_now().applied_current_ma[0] == 1000.0
            status = {c: v[0x2103] for c, v in pdos if c < 0x200}
            assert status[0x181] == StatusBit.OPERATION_ENABLED | StatusBit.CURRENT_LIMIT_ACTIVE
            # watchdog 5 ms on node 1 (20 ms on the others): trips on the 3rd SYNC (6 ms)
            node1.emcy.reset()
            rig.syncs(2)
            assert node1.emcy.log == []
            rig.syncs(1)
            wait_until(lambda: len(node1.emcy.log) == 1)
            assert (node1.emcy.log[0].code, node1.emcy.log[0].register) == (0x8250, 0x11)
            assert rig.nodes[2].emcy.log == []
            assert node1.sdo[0x1001].raw == 0x11  # error register, live
            assert node1.sdo[0x6041].raw & 0x4008 == 0x4008  # fault + watchdog expired
        finally:
            master.close()


def test_nmt_stop_is_seen_in_the_heartbeat_and_silences_sdo() -> None:
    with make_rig() as rig:
        rig.nodes[2].nmt.state = "STOPPED"
        rig.syncs(51, answers=None)  # 100 ms at 500 Hz: one heartbeat each
        # (canopen's notifier thread hands the heartbeats over: wait for it)
        wait_until(lambda: len(rig.heartbeats[1]) >= 2 and len(rig.heartbeats[2]) >= 2)
        assert rig.heartbeats[2][-1] == NmtState.STOPPED
        assert rig.heartbeats[1][-1] == NmtState.PRE_OPERATIONAL
        rig.nodes[2].sdo.RESPONSE_TIMEOUT = 0.05
        with pytest.raises(SdoCommunicationError):
            _ = rig.nodes[2].sdo[0x1000].raw
        rig.nodes[2].nmt.state = "PRE-OPERATIONAL"
        rig.arm_settle()
        assert rig.nodes[2].sdo[0x1018][1].raw == 0x42455254
