"""Scripted BERT II drives for the driver tests: the device side of a virtual bus.

:class:`FakeDrives` opens its own python-can ``virtual`` bus on a channel and
plays every configured drive:

* SDO server: one ``canopen.LocalNode`` per drive with ``drivers/bert2_drive.eds``
  (identity, heartbeat time, TPDO2 type, watchdog, current limit); writes are
  recorded in :attr:`FakeNode.writes`.
* NMT: reset (boot-up heartbeat), start, stop, pre-operational.
* Heartbeats every producer time by the shared clock, checked whenever the drives
  run (so a :class:`~berthil.clock.ManualClock` run is deterministic).
* SYNC: TPDO1 from every operational drive, TPDO2 every N-th SYNC since NMT
  start, all built by :mod:`berthil.protocol.codec`.
* RPDO1: decoded and recorded; the enable sequence (shutdown, switch on, enable
  operation, as drivers/README.md), fault reset (rising edge), current limit,
  command watchdog by the clock.

No thread: the drives run when :meth:`FakeDrives.pump` is called. The rig hands
``pump`` to the client as its idle hook, so the client runs the drives in its own
thread whenever it would wait for them (single-threaded, deterministic, and a
silent drive costs no waiting).

Switches per drive (:class:`FakeNode`) corrupt, drop, repeat or skip single
TPDO1 frames, keep a drive silent, mute its heartbeat, refuse to enable or
to boot; :meth:`FakeDrives.emergency` and :meth:`FakeDrives.inject` put
arbitrary EMCY or raw frames on the bus.
"""

from __future__ import annotations

import contextlib
import itertools
import struct
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
import numpy as np
from can.interfaces import virtual

from berthil.clock import Clock, ManualClock, MonotonicClock
from berthil.config import BerthilConfig, load_config
from berthil.driver import CommandReport, DriveClient, FeedbackSet
from berthil.errors import ProtocolError
from berthil.paths import DRIVERS_DIR
from berthil.protocol.codec import (
    EMCY_ERROR_REGISTER,
    AliveCounter,
    AliveCounterCheck,
    Command,
    NmtCommand,
    NmtState,
    StatusBit,
    Statusword,
    decode_command,
    decode_nmt,
    encode_emcy,
    encode_feedback_fast,
    encode_feedback_slow,
    encode_heartbeat,
)
from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_NMT,
    COB_ID_RPDO1_BASE,
    COB_ID_SYNC,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
)

EDS_PATH = DRIVERS_DIR / "bert2_drive.eds"
_channel_numbers = itertools.count()

#: Overrides every driver test starts from: a TPDO2 every 5 SYNCs so it shows up in
#: short runs (the fake drives are pumped by the client: no real-time waits).
TEST_OVERRIDES: tuple[str, ...] = (
    "bus.interface=virtual",
    "bus.tpdo2_every_n_syncs=5",
    "driver.boot_timeout_s=2.0",
    "driver.sdo_timeout_s=0.5",
    "driver.stop_cycles=3",
)


def unique_channel() -> str:
    """A virtual channel name no other test uses (alphanumeric: candump log friendly)."""
    return f"berthiltest{next(_channel_numbers)}x{id(object()) % 100000}"


@dataclass(eq=False)
class FakeNode:
    """One scripted drive: its state, its switches and what it received."""

    node_id: int
    position_counts: int = 0
    velocity_mrad_s: int = 0
    bridge_counts: int = 0
    nmt_state: int = NmtState.PRE_OPERATIONAL
    enabled: bool = False
    power: int = 0
    """CiA 402-like: 0 switch on disabled, 1 ready to switch on, 2 switched on, 3 enabled."""
    fault: bool = False
    watchdog_expired: bool = False
    current_limit_active: bool = False
    applied_current_ma: int = 0
    # switches
    silent: bool = False
    """Answer no SYNC at all (counter not advanced)."""
    silent_syncs: int = 0
    """Answer none of the next this many SYNCs (counter not advanced)."""
    tamper: deque[str] = field(default_factory=deque)
    """One entry per coming TPDO1: crc, length, repeat, skip, drop (lost: counter advanced)."""
    mute_heartbeat: bool = False
    ignore_enable: bool = False
    no_bootup: bool = False
    # records
    commands: list[tuple[float, Command]] = field(default_factory=list)
    rejected_commands: int = 0
    command_verdicts: list[str] = field(default_factory=list)
    writes: dict[tuple[int, int], int] = field(default_factory=dict)
    nmt_log: list[int] = field(default_factory=list)
    # internals
    fast_alive: AliveCounter = field(default_factory=AliveCounter)
    slow_alive: AliveCounter = field(default_factory=AliveCounter)
    command_check: AliveCounterCheck = field(default_factory=AliveCounterCheck)
    last_fast: bytes = b""
    sync_count: int = 0
    last_command_s: float = 0.0
    last_heartbeat_s: float = float("-inf")
    prev_fault_reset: bool = False

    def param(self, index: int, sub: int, default: int) -> int:
        return self.writes.get((index, sub), default)

    @property
    def status(self) -> int:
        return (
            (StatusBit.OPERATION_ENABLED if self.enabled else 0)
            | (StatusBit.FAULT if self.fault else 0)
            | (StatusBit.CURRENT_LIMIT_ACTIVE if self.current_limit_active else 0)
            | (StatusBit.WATCHDOG_EXPIRED if self.watchdog_expired else 0)
        )

    @property
    def statusword(self) -> int:
        word = Statusword.READY_TO_SWITCH_ON
        if self.enabled:
            word |= Statusword.SWITCHED_ON | Statusword.OPERATION_ENABLED
        if self.fault:
            word |= Statusword.FAULT
        if self.current_limit_active:
            word |= Statusword.INTERNAL_LIMIT_ACTIVE
        if self.watchdog_expired:
            word |= Statusword.WATCHDOG_EXPIRED
        return int(word)


class _NoTask:
    def stop(self) -> None:
        pass

    def update(self, data: bytes) -> None:
        pass


class _FakeNetwork(canopen.Network):
    """canopen network (never connected: no notifier) whose periodic sends do nothing:
    the fake sends its own heartbeats."""

    def send_periodic(self, *args: Any, **kwargs: Any) -> Any:
        return _NoTask()


class FakeDrives:
    """The scripted drives on ``channel``; use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        channel: str,
        node_ids: Sequence[int] = (1, 2, 3, 4),
        *,
        clock: Clock,
        watchdog: bool = True,
    ) -> None:
        self.clock = clock
        self.watchdog = watchdog
        self.nodes: dict[int, FakeNode] = {n: FakeNode(n) for n in node_ids}
        self.rx_log: list[tuple[int, bytes]] = []
        """Every frame the drives received: (COB-ID, data)."""
        self.syncs = 0
        self.bus: Any = can.Bus(interface="virtual", channel=channel)  # a VirtualBus
        self.network = _FakeNetwork(self.bus)
        self.local: dict[int, canopen.LocalNode] = {}
        for node_id in node_ids:
            local = canopen.LocalNode(node_id, str(EDS_PATH))
            local.add_write_callback(self._recorder(self.nodes[node_id]))
            self.network.add_node(local)
            self.local[node_id] = local

    # ---------------------------------------------------------------- scripting

    def node(self, node_id: int) -> FakeNode:
        return self.nodes[node_id]

    def set(self, node_id: int, **attrs: Any) -> None:
        """Change switches or values of a drive (checked names)."""
        node = self.nodes[node_id]
        for name, value in attrs.items():
            if not hasattr(node, name):
                raise AttributeError(f"FakeNode has no attribute {name!r}")
            setattr(node, name, value)

    def set_identity(self, node_id: int, *, vendor_id: int) -> None:
        """Make the drive report another vendor id (0x1018:01)."""
        self.local[node_id].data_store.setdefault(0x1018, {})[1] = struct.pack("<I", vendor_id)

    def emergency(self, node_id: int, code: int) -> None:
        """Latch a fault in the drive (power stage off) and send its EMCY."""
        node = self.nodes[node_id]
        node.fault = True
        node.enabled = False
        register = int(EMCY_ERROR_REGISTER.get(code, 0x01))  # type: ignore[call-overload]
        self._send(COB_ID_EMCY_BASE + node_id, encode_emcy(node_id, code, register))

    def inject(
        self, cob_id: int, data: bytes, *, extended: bool = False, remote: bool = False
    ) -> None:
        """Put any frame on the bus."""
        msg = can.Message(
            arbitration_id=cob_id,
            data=data,
            is_extended_id=extended,
            is_remote_frame=remote,
            dlc=len(data),
        )
        self.bus.send(msg)

    def commands(self, node_id: int) -> list[Command]:
        return [c for _, c in self.nodes[node_id].commands]

    def pump(self) -> int:
        """Run the drives once: heartbeats due, then every frame queued for them.

        Returns the number of frames handled and sent (0: nothing happened), as the
        client's idle hook expects.
        """
        count = 0
        for frame in self._heartbeats_due(self.clock.now_s()):
            self._send(*frame)
            count += 1
        recv = self.bus.recv
        while (msg := recv(0.0)) is not None:
            count += 1 + self.on_message_received(msg)
        return count

    def settle(self) -> None:
        """Handle every frame already sent to the drives."""
        self.pump()

    def close(self) -> None:
        self.bus.shutdown()

    def __enter__(self) -> FakeDrives:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- device side

    def on_message_received(self, msg: can.Message) -> int:
        """Handle one frame (SDO requests go to canopen's servers); returns frames sent."""
        cob_id = msg.arbitration_id
        data = bytes(msg.data)
        self.rx_log.append((cob_id, data))
        out: list[tuple[int, bytes]] = []
        if cob_id == COB_ID_SYNC:
            out = self._on_sync()
        elif cob_id == COB_ID_NMT:
            out = self._on_nmt(data)
        elif COB_ID_RPDO1_BASE < cob_id <= COB_ID_RPDO1_BASE + 127:
            self._on_command(cob_id - COB_ID_RPDO1_BASE, data)
        else:
            self.network.notify(cob_id, msg.data, msg.timestamp)  # SDO servers answer
        for frame in out:
            self._send(*frame)
        return len(out)

    def _recorder(self, node: FakeNode) -> Callable[..., None]:
        def on_write(index: int, subindex: int, od: Any, data: bytes, **_: Any) -> None:
            node.writes[(index, subindex)] = int(od.decode_raw(data))

        return on_write

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _heartbeats_due(self, now: float) -> list[tuple[int, bytes]]:
        out = []
        for node in self.nodes.values():
            period_s = node.param(0x1017, 0, 100) / 1000.0
            if node.mute_heartbeat or period_s <= 0 or node.nmt_state == NmtState.BOOT_UP:
                continue
            if now - node.last_heartbeat_s >= period_s:
                node.last_heartbeat_s = now
                out.append(
                    (
                        COB_ID_HEARTBEAT_BASE + node.node_id,
                        encode_heartbeat(node.node_id, node.nmt_state),
                    )
                )
        return out

    def _on_nmt(self, data: bytes) -> list[tuple[int, bytes]]:
        try:
            frame = decode_nmt(data)
        except ProtocolError:
            return []
        now = self.clock.now_s()
        out = []
        for node in self.nodes.values():
            if frame.node_id not in (0, node.node_id):
                continue
            node.nmt_log.append(frame.command)
            node.power = 0 if frame.command != NmtCommand.START else node.power
            if frame.command in (NmtCommand.RESET_COMMUNICATION, NmtCommand.RESET_NODE):
                node.enabled = False
                node.nmt_state = NmtState.BOOT_UP
                if not node.no_bootup:
                    out.append((COB_ID_HEARTBEAT_BASE + node.node_id, bytes([NmtState.BOOT_UP])))
                    node.nmt_state = NmtState.PRE_OPERATIONAL
                    node.last_heartbeat_s = now
            elif frame.command == NmtCommand.START and node.nmt_state != NmtState.BOOT_UP:
                node.nmt_state = NmtState.OPERATIONAL
                node.sync_count = 0
                node.command_check.reset()
                node.last_command_s = now
            elif frame.command == NmtCommand.STOP and node.nmt_state != NmtState.BOOT_UP:
                node.nmt_state = NmtState.STOPPED
                node.enabled = False
            elif frame.command == NmtCommand.ENTER_PRE_OPERATIONAL:
                node.nmt_state = NmtState.PRE_OPERATIONAL
                node.enabled = False
        return out

    def _on_sync(self) -> list[tuple[int, bytes]]:
        self.syncs += 1
        now = self.clock.now_s()
        out = self._heartbeats_due(now)
        slow = []
        for node in self.nodes.values():
            if node.nmt_state != NmtState.OPERATIONAL:
                continue
            node.sync_count += 1
            watchdog_s = node.param(0x2201, 0, 20) / 1000.0
            if self.watchdog and node.enabled and now - node.last_command_s > watchdog_s:
                node.enabled = False
                node.power = 0
                node.watchdog_expired = True
                node.applied_current_ma = 0
            if node.silent:
                continue
            if node.silent_syncs > 0:
                node.silent_syncs -= 1
                continue
            frame = self._fast_frame(node)
            if frame is not None:
                out.append(frame)
            if node.sync_count % node.param(0x1801, 2, 50) == 0:
                data = encode_feedback_slow(
                    node.node_id,
                    node.applied_current_ma,
                    node.statusword,
                    node.slow_alive.next(),
                    saturate=True,
                )
                slow.append((COB_ID_TPDO2_BASE + node.node_id, data))
        return out + slow

    def _fast_frame(self, node: FakeNode) -> tuple[int, bytes] | None:
        cob_id = COB_ID_TPDO1_BASE + node.node_id
        tamper = node.tamper.popleft() if node.tamper else None
        if tamper == "repeat" and node.last_fast:
            return cob_id, node.last_fast
        if tamper == "skip":
            node.fast_alive.next()
        data = encode_feedback_fast(
            node.node_id,
            node.position_counts,
            node.velocity_mrad_s,
            node.bridge_counts,
            node.status,
            node.fast_alive.next(),
            saturate=True,
        )
        node.last_fast = data
        if tamper == "drop":
            return None
        if tamper == "crc":
            data = data[:-1] + bytes([data[-1] ^ 0x5A])
        elif tamper == "length":
            data = data[:7]
        return cob_id, data

    def _on_command(self, node_id: int, data: bytes) -> None:
        node = self.nodes.get(node_id)
        if node is None:
            return
        try:
            cmd = decode_command(node_id, data)
        except ProtocolError:
            node.rejected_commands += 1
            return
        now = self.clock.now_s()
        node.command_verdicts.append(node.command_check.check(cmd.alive).reason)
        node.commands.append((now, cmd))
        node.last_command_s = now
        if node.nmt_state != NmtState.OPERATIONAL:
            return
        reset = cmd.fault_reset and not node.prev_fault_reset
        if reset:
            node.fault = False
        node.prev_fault_reset = cmd.fault_reset
        if reset or node.fault or cmd.quick_stop:
            node.power = 0
        elif not cmd.switch_on:  # shutdown
            node.power = 1
        elif not cmd.enable_operation:  # switch on
            node.power = 2 if node.power >= 1 else 0
        elif node.power >= 2:  # enable operation
            node.power = 3
        enable = node.power == 3
        if enable and not node.fault and not node.ignore_enable:
            node.enabled = True
            node.watchdog_expired = False
        else:
            node.enabled = False
        limit = node.param(0x2202, 0, 3000)
        if node.enabled:
            node.applied_current_ma = int(np.clip(cmd.current_ma, -limit, limit))
            node.current_limit_active = abs(cmd.current_ma) > limit
        else:
            node.applied_current_ma = 0
            node.current_limit_active = False


# -------------------------------------------------------------------- the rig


@dataclass
class Rig:
    """A client and its fake drives on one private virtual channel."""

    cfg: BerthilConfig
    clock: Clock
    fake: FakeDrives
    client: DriveClient
    channel: str

    @property
    def manual_clock(self) -> ManualClock:
        """The rig's clock, which must be a ManualClock for the test asking."""
        if not isinstance(self.clock, ManualClock):
            raise TypeError("this rig runs on real time")
        return self.clock

    def begin(self) -> FeedbackSet:
        """Advance the (manual) clock by one period, sync and collect."""
        if isinstance(self.clock, ManualClock):
            self.clock.advance(self.client.cycle_period_s)
        self.client.sync()
        return self.client.collect()

    def cycle(self, current_ma: Any = None) -> tuple[FeedbackSet, CommandReport]:
        """One control period: :meth:`begin`, then send ``current_ma`` (default 0 mA)."""
        fb = self.begin()
        n = len(self.client.node_ids)
        report = self.client.send_commands(np.zeros(n) if current_ma is None else current_ma)
        return fb, report

    def mark(self) -> dict[int, int]:
        """Per drive, how many commands it has received, once it has caught up with the bus."""
        self.fake.settle()
        return {i: len(n.commands) for i, n in self.fake.nodes.items()}

    def commands_since(self, mark: dict[int, int]) -> dict[int, list[tuple[int, int]]]:
        """``(current_ma, control)`` each drive received after ``mark`` (caught up first)."""
        self.fake.settle()
        return {
            i: [(c.current_ma, c.control) for c in self.fake.commands(i)[mark[i] :]]
            for i in self.fake.nodes
        }


def rig_config(*overrides: str, channel: str) -> BerthilConfig:
    return load_config(overrides=[*TEST_OVERRIDES, f"bus.channel={channel}", *overrides])


@contextlib.contextmanager
def make_rig(
    *overrides: str,
    clock: Clock | None = None,
    bring_up: bool = True,
    client_bus: Callable[[BerthilConfig], can.BusABC] | None = None,
    watchdog: bool = True,
) -> Iterator[Rig]:
    """A fresh channel, fake drives and a client; everything is shut down after, and checked.

    Args:
        overrides: ``--set`` style config overrides on top of :data:`TEST_OVERRIDES`.
        clock: shared by client and fake drives (default: a ManualClock).
        bring_up: run ``client.bring_up()`` before yielding.
        client_bus: open the client's bus yourself (e.g. without filters, or wrapped).
        watchdog: the fake drives enforce the command watchdog.
    """
    channel = unique_channel()
    cfg = rig_config(*overrides, channel=channel)
    clk = clock if clock is not None else ManualClock(100.0)
    fake = FakeDrives(channel, cfg.bus.node_ids, clock=clk, watchdog=watchdog)
    bus = client_bus(cfg) if client_bus is not None else None
    client = DriveClient.from_config(cfg, clock=clk, bus=bus, idle=fake.pump)
    try:
        if bring_up:
            client.bring_up()
        yield Rig(cfg, clk, fake, client, channel)
    finally:
        client.shutdown()
        if bus is not None:
            bus.shutdown()
        fake.close()
        leaked = virtual.channels.get(channel)
        assert not leaked, f"{len(leaked or [])} bus(es) left open on {channel}"


__all__ = [
    "EDS_PATH",
    "TEST_OVERRIDES",
    "FakeDrives",
    "FakeNode",
    "ManualClock",
    "MonotonicClock",
    "Rig",
    "make_rig",
    "rig_config",
    "unique_channel",
]
