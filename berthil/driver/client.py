"""The master side of the BERT II drive bus: bring-up, the SYNC cycle, faults.

States (:class:`~berthil.driver.types.DriverState`)::

    DISCONNECTED --connect--> CONNECTED --configure--> CONFIGURING --> PRE_OPERATIONAL
    PRE_OPERATIONAL --start--> OPERATIONAL --enable--> ENABLED
    ENABLED --stop--> STOPPED --enable--> ENABLED
    any cycling state --fault--> FAULT --reenable--> ENABLED
    any --shutdown--> CLOSED

*Cycling* states (OPERATIONAL, ENABLED, STOPPED, FAULT) exchange PDOs: the
caller runs, once per control period, :meth:`DriveClient.sync`,
:meth:`DriveClient.collect` (one consistent :class:`FeedbackSet`) and
:meth:`DriveClient.send_commands`. Only ENABLED applies the currents asked
for; every other cycling state sends 0 mA with the enable bit off, which keeps
the drives' command watchdogs fed while the arm is stopped. (Most callers use a
session, :mod:`berthil.session`, which runs this cycle.)

One reader, in the caller's thread
----------------------------------
The client reads the bus itself (:mod:`berthil.driver.receive`): ``sync``
first takes in whatever is already queued, ``collect`` reads until the cycle's
frames are in or its deadline passes, and every wait of the bring-up (boot-up,
SDO response, enable) reads the same way. Every frame is classified by COB-ID
and dispatched as it is read (TPDO1, TPDO2, heartbeat, EMCY into the state and
health counters, SDO responses to canopen's SDO client), so nothing is dropped
while waiting for one id, and there is no thread hand-off per cycle. canopen
(:mod:`berthil.driver.bringup`) does the SDO protocol without its notifier
thread, so SDO works between any two cycles, in every mode.

With an *idle hook* (``idle=``, e.g. the in-process emulator's ``pump``) the
client runs the device side in its own thread whenever it would wait
(lock-step): a cycle's feedback is fresh when the emulator answered that SYNC,
decided by the frames, not by a clock.

Time
----
Ages, deadlines (heartbeat consumer time, enable timeout) and the pacing of
the client's own loops (enable, stop, re-enable) use the injected
:class:`~berthil.clock.Clock`. The one exception is the real-time *wait* for
frames (no idle hook): a thread blocked on I/O can only be woken by the OS, so
``driver.feedback_timeout_s`` (from the SYNC) and the SDO and boot timeouts are
wall-clock bounds. With a real-time clock, a frame's arrival is taken from its
python-can receive stamp (a heartbeat read a period late keeps its true age);
with a simulated clock (:class:`~berthil.clock.ManualClock`) it is the clock's
time when read, so every age a test asserts is exact.

Frame checks
------------
Every received frame is checked for length, E2E CRC-8, reserved bits and
alive counter (:mod:`berthil.protocol.codec`); a failing frame is counted per
:class:`~berthil.driver.health.RejectReason` and never reaches the state. A
skipped alive counter is accepted only when it skips no more frames than the
client already knows are lost (cycles in which nothing valid arrived from that
drive), as AUTOSAR E2E profile 11 does with its "OK, some lost" status; any
other skip, and every repeated counter, is rejected, and a rejected frame never
moves the expectation (only two consecutive counters re-sync it). A second valid
TPDO1 of one drive in one cycle is a conflict (neither is taken); a position that
jumped further than its velocities allow is implausible (see
:mod:`berthil.driver.receive`). The client's own RPDO1 counter advances only when a
frame was sent, so a failed send never makes the stop command after it look skipped
to the drive.

Faults
------
At the end of each collect, :func:`~berthil.driver.judge.judge_cycle` (pure)
turns the cycle's numbers into faults (feedback or TPDO2 lost, heartbeat lost,
EMCY, fault bit, "operation enabled" off while enabled, an applied current outside
the range commanded); a new fault is latched, 0 mA with enable off (shutdown) goes
to every drive for that cycle at once, and the state is FAULT. A healthy cycle (every
TPDO1 fresh with good status bits, no TPDO2 due, no event, young heartbeats), in which it
would find nothing, skips it.

Enabling (:meth:`DriveClient.enable`) is a transition: shutdown, switch on, enable
operation, one command per cycle (:data:`ENABLE_SEQUENCE`); a drive that reset
silently comes back switch-on disabled and stays off while the client keeps sending
enable operation, so the client sees it drop out and faults.

Cycle membership
----------------
The bus has no SYNC counter, so a TPDO1 belongs to the cycle in whose collect
it is read; one still queued when the next SYNC is about to go out is taken
into the state (if valid) and counted as late, and its cycle stayed degraded.
TPDO2 phase: the first TPDO2 is due at the ``bus.tpdo2_every_n_syncs``-th SYNC
after NMT start; after each one the client expects the next N SYNCs later and
waits for it in that cycle (a drive with another phase is followed after its first).

Not thread-safe: one thread runs the client (``health()`` may be called from
another; it copies counters).
"""

from __future__ import annotations

import logging
import math
import operator
import time
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, SupportsIndex

import can
import numpy as np
import numpy.typing as npt
from canopen.sdo.exceptions import SdoError as CanopenSdoError

from berthil.bus.factory import (
    FrameBurstSender,
    FrameSender,
    configured_bus_load,
    describe_bus,
    frame_burst_sender,
    frame_sender,
    one_by_one,
    open_bus,
)
from berthil.bus.od import (
    OD_COMMAND_WATCHDOG_TIME_MS,
    OD_CURRENT_LIMIT_MA,
    OD_HEARTBEAT_PRODUCER_TIME_MS,
    OD_TPDO2_TRANSMISSION_TYPE,
    ObjectAddress,
)
from berthil.bus.virtual import FramesNotSent
from berthil.clock import Clock, MonotonicClock
from berthil.config.driver_schema import DriverConfig
from berthil.config.schema import BusConfig
from berthil.driver.bringup import MasterNetwork, MasterNode, check_eds, configure_drive
from berthil.driver.errors import (
    BootTimeout,
    BusError,
    CommandError,
    DriveFault,
    DriverError,
    EnableTimeout,
    Fault,
    FaultReason,
    SdoError,
    StateError,
)
from berthil.driver.health import HealthMonitor, HealthSnapshot
from berthil.driver.judge import judge_cycle
from berthil.driver.receive import FrameTap, IdleHook, Receiver
from berthil.driver.types import (
    CYCLING_STATES,
    BoolArray,
    CommandReport,
    DriverState,
    FeedbackSet,
    FloatArray,
    RawFeedback,
)
from berthil.drives import DriveSet
from berthil.errors import ConfigError
from berthil.paths import resolve
from berthil.protocol.codec import (
    ALIVE_MODULO,
    CONTROL_ENABLE_OPERATION,
    CONTROL_SHUTDOWN,
    CONTROL_SWITCH_ON,
    CURRENT_MA_VALID,
    NEXT_ALIVE,
    ControlBit,
    NmtCommand,
    StatusBit,
    encode_command,
    encode_commands_values,
    encode_nmt,
    encode_sync,
)
from berthil.protocol.ids import COB_ID_NMT, COB_ID_RPDO1_BASE, COB_ID_SYNC

if TYPE_CHECKING:
    from berthil.config.schema import BerthilConfig

_log = logging.getLogger(__name__)

_SYNC = encode_sync()
_RUN = CONTROL_ENABLE_OPERATION
"""Control bits of every command while ENABLED."""
ENABLE_SEQUENCE: tuple[int, ...] = (
    CONTROL_SHUTDOWN,
    CONTROL_SWITCH_ON,
    CONTROL_ENABLE_OPERATION,
    CONTROL_ENABLE_OPERATION,
    CONTROL_ENABLE_OPERATION,
)
"""What :meth:`DriveClient.enable` sends, one command per cycle, until every drive reports
operation enabled: shutdown, switch on, enable operation (CiA 402-like); repeated from the
start if a drive is not enabled after three cycles of enable operation (a lost frame)."""


class DriveClient:
    """Master-side client of the BERT II drives on one CAN bus.

    Args:
        bus_cfg: the ``bus:`` config (node ids, rates, heartbeat times).
        driver_cfg: the ``driver:`` config (timeouts, limits, bring-up values).
        drives: drive parameters in joint order; their node ids must be
            ``bus_cfg.node_ids`` in the same order. Current limits come from here.
        clock: time source for ages, deadlines and pacing (default: monotonic).
        bus: an open python-can bus to use instead of opening one from
            ``bus_cfg``; the caller keeps ownership and shuts it down.
        idle: lock-step: the in-process device side to run whenever the client would
            wait for frames (see :data:`~berthil.driver.receive.IdleHook`); ``None``:
            wait in real time.
        rx_timestamps: place received frames on ``clock`` by their python-can receive
            stamps; default: when ``clock`` is a real-time :class:`MonotonicClock`.

    Raises:
        ConfigError: node ids of ``drives`` and ``bus_cfg`` differ, or the EDS
            lacks an object the bring-up needs.
        BusLoadError: the configured cycle would load the bus above 80 % (worst
            case) and ``bus.accept_overload`` is false.
    """

    def __init__(
        self,
        bus_cfg: BusConfig,
        driver_cfg: DriverConfig,
        drives: DriveSet,
        *,
        clock: Clock | None = None,
        bus: can.BusABC | None = None,
        idle: IdleHook | None = None,
        rx_timestamps: bool | None = None,
    ) -> None:
        if tuple(drives.node_ids) != tuple(bus_cfg.node_ids):
            raise ConfigError(
                "drives / bus",
                "bus.node_ids",
                f"{list(bus_cfg.node_ids)} must equal the drive parameters' node ids in joint"
                f" order {list(drives.node_ids)}",
            )
        self._bus_cfg = bus_cfg
        self._cfg = driver_cfg
        self._drives = drives
        self._clock: Clock = clock if clock is not None else MonotonicClock()
        self._eds_path = resolve(driver_cfg.eds_path)
        check_eds(self._eds_path)
        self.bus_load, self.bus_load_warnings = configured_bus_load(bus_cfg)
        """The worst-case bus load this run is configured for, and its warnings."""
        _log.info(
            "bus load configured: %.1f%% worst case (%.1f%% nominal) at %g Hz",
            100.0 * self.bus_load.load_worst,
            100.0 * self.bus_load.load_nominal,
            bus_cfg.control_rate_hz,
        )
        for warning in self.bus_load_warnings:
            _log.warning("%s", warning)
        self.node_ids: tuple[int, ...] = tuple(bus_cfg.node_ids)
        """Drive node ids in joint order."""
        self.joint_names: tuple[str, ...] = drives.joint_names
        self.cycle_period_s: float = 1.0 / bus_cfg.control_rate_hz
        """Control period [s]."""
        self.feedback_timeout_s: float = driver_cfg.feedback_timeout_for(self.cycle_period_s)
        """Real-time wait for a cycle's feedback, counted from its SYNC [s]."""
        n = len(self.node_ids)
        self._n = n
        self._limit_ma: FloatArray = np.minimum(
            drives.current_limit_ma, float(CURRENT_MA_VALID)
        ).astype(np.float64)

        self._bus: can.BusABC | None = bus
        self._tx: FrameSender | None = frame_sender(bus) if bus is not None else None
        self._tx_burst: FrameBurstSender | None = (
            frame_burst_sender(bus) if bus is not None else None
        )
        self._tx_tapped: FrameBurstSender = one_by_one(self._send_tapped)
        """The bursts while taps are on: frame by frame, each tapped just before it is sent."""
        self._owns_bus = bus is None
        self._iface: str | None = bus_cfg.interface
        self._channel: str | None = bus_cfg.channel
        if bus is not None:
            self._iface, self._channel = describe_bus(bus)
        self._network: MasterNetwork | None = None
        self._nodes: dict[int, MasterNode] = {}
        self._health = HealthMonitor(self.node_ids)
        self._rx = Receiver(
            self.node_ids,
            tpdo2_every_n_syncs=bus_cfg.tpdo2_every_n_syncs,
            health=self._health,
            clock=self._clock,
            sdo_notify=self._sdo_notify,
            rx_timestamps=(
                isinstance(self._clock, MonotonicClock) if rx_timestamps is None else rx_timestamps
            ),
            rad_per_count=drives.rad_per_count.tolist(),
            period_s=self.cycle_period_s,
            position_jump_margin_rad=driver_cfg.position_jump_margin_rad,
        )
        self._rx.idle = idle
        self._rx.bus = bus
        self._cycle_complete = self._rx.cycle_complete
        """(Bound once: what collect waits for.)"""
        self._rx.interface, self._rx.channel = self._iface, self._channel
        self._rx_failure: BusError | None = None
        """A receive error met outside collect (the drain before a SYNC), raised by collect."""

        self._state = DriverState.DISCONNECTED
        self._faults: list[Fault] = []
        self._cob_ids_command = tuple(COB_ID_RPDO1_BASE + node_id for node_id in self.node_ids)
        self._tx_alive = bytearray(n)
        """Next RPDO1 alive counter [0..15] per drive, joint order (bytes: one translate
        advances them all); advanced only when the frame was sent."""
        self._t_sync_s = math.nan
        self._t_sync_wall_s = math.nan
        self._commands_cycle = -1
        self._sent_history: deque[list[int]] = deque(
            maxlen=driver_cfg.applied_current_window_cycles
        )
        """The currents put on the wire in the last cycles [mA], oldest first (for the
        applied-current check)."""
        self._zero_list = [0] * n
        self._zero_ma = np.zeros(n, dtype=np.int64)
        self._zero_ma.setflags(write=False)  # shared by every zero CommandReport
        self._limit_list: list[float] = self._limit_ma.tolist()
        self._min_limit: float = min(self._limit_list)
        """The smallest current limit [mA]: a command within it is clamped nowhere."""
        self._rad_per_count: tuple[float, ...] = tuple(drives.rad_per_count.tolist())
        """The TPDO1 position unit [rad/count], joint order."""
        self._no_clamp = np.zeros(n, dtype=bool)
        self._no_clamp.setflags(write=False)
        self._last_report = CommandReport(0, self._zero_ma, 0, self._no_clamp, applied=False)
        self._consumer_s = bus_cfg.heartbeat_consumer_time_ms / 1000.0
        """The heartbeat consumer time [s], as :func:`judge_cycle` computes it."""
        self._judge_shortcut = driver_cfg.max_missed_cycles >= 0
        """Take the healthy-cycle shortcut in :meth:`collect` (a test turns it off to
        compare both paths; with a negative ``max_missed_cycles`` every cycle is judged)."""
        self._streaks_zero = False
        """Every drive's ``missed_streak`` is 0 (only collect makes one grow): a healthy
        cycle need not reset them."""
        self._all_fresh = [True] * n
        self._none_fresh = [False] * n
        """The fresh / slow_fresh lists of a healthy cycle, shared read-only by its sets."""

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_config(
        cls,
        cfg: BerthilConfig,
        *,
        clock: Clock | None = None,
        bus: can.BusABC | None = None,
        idle: IdleHook | None = None,
    ) -> DriveClient:
        """A client for the whole berthil config (drive parameters from ``drives.params_path``)."""
        drives = DriveSet.load(resolve(cfg.drives.params_path))
        return cls(cfg.bus, cfg.driver, drives, clock=clock, bus=bus, idle=idle)

    # ------------------------------------------------------------------ properties

    @property
    def state(self) -> DriverState:
        return self._state

    @property
    def faults(self) -> tuple[Fault, ...]:
        """Latched faults, oldest first (empty unless the state is FAULT)."""
        return tuple(self._faults)

    @property
    def bus(self) -> can.BusABC | None:
        """The python-can bus (``None`` before :meth:`connect`)."""
        return self._bus

    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def idle(self) -> IdleHook | None:
        """The lock-step idle hook (``None``: real-time waits); may be changed any time."""
        return self._rx.idle

    @idle.setter
    def idle(self, hook: IdleHook | None) -> None:
        self._rx.idle = hook

    @property
    def cycle(self) -> int:
        """Index of the last SYNC sent (0 before the first since NMT start)."""
        return self._rx.cycle

    @property
    def last_sync_s(self) -> float:
        """Clock time the last SYNC was sent [s] (NaN before the first)."""
        return self._t_sync_s

    @property
    def current_limit_ma(self) -> FloatArray:
        """Per-joint current limit applied by :meth:`send_commands` [mA], shape (n,)."""
        limit: FloatArray = self._limit_ma.copy()
        return limit

    def health(self) -> HealthSnapshot:
        """Counters and ages at the clock's current time."""
        return self._health.snapshot(self._clock.now_s())

    def add_frame_tap(self, tap: FrameTap) -> None:
        """Call ``tap(t_s, cob_id, data, is_rx)`` for every frame sent or received.

        ``t_s`` is the client's clock time (simulated time in lock-step). Taps run in
        the client's thread, in bus order; keep them cheap. No tap, no cost.
        """
        self._rx.taps.append(tap)

    def __enter__(self) -> DriveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ bring-up

    def connect(self) -> None:
        """Open the bus (unless one was given) and attach the drives' object dictionaries."""
        self._require({DriverState.DISCONNECTED}, "connect")
        if self._bus is None:
            self._bus = open_bus(self._bus_cfg)
            self._iface, self._channel = describe_bus(self._bus)
        self._tx = frame_sender(self._bus)
        self._tx_burst = frame_burst_sender(self._bus)
        try:
            network = MasterNetwork(self._bus, self._send_raw)
            for node_id in self.node_ids:
                node = MasterNode(node_id, self._eds_path, self._rx.wait, self._cfg.sdo_timeout_s)
                network.add_node(node)
                self._nodes[node_id] = node
        except BaseException:
            if self._owns_bus and self._bus is not None:
                self._bus.shutdown()
                self._bus = None
            raise
        self._network = network
        self._rx.bus = self._bus
        self._rx.interface, self._rx.channel = self._iface, self._channel
        self._state = DriverState.CONNECTED

    def configure(self) -> None:
        """NMT reset communication, wait for boot-up, then check and configure each drive by SDO.

        Reads device type (0x1000) and identity (0x1018 vendor id, product code)
        and compares them with the EDS; writes and reads back the heartbeat
        producer time (0x1017), the TPDO2 transmission type (0x1801:02 =
        ``bus.tpdo2_every_n_syncs``), the command watchdog time (0x2201) and
        the current limit (0x2202, from the drive parameters).

        Raises:
            BootTimeout, SdoError, DeviceMismatch, BusError.
        """
        self._require(
            {
                DriverState.CONNECTED,
                DriverState.CONFIGURING,
                DriverState.PRE_OPERATIONAL,
                DriverState.OPERATIONAL,
                DriverState.STOPPED,
                DriverState.FAULT,
            },
            "configure",
        )
        self._state = DriverState.CONFIGURING
        rx = self._rx
        rx.nmt_started = False
        rx.collecting = False
        rx.drain()  # frames of before the reset: heartbeats of the old state
        rx.bootup = [False] * self._n
        for node_id in self.node_ids:
            self._send(COB_ID_NMT, encode_nmt(NmtCommand.RESET_COMMUNICATION, node_id))
        deadline = time.perf_counter() + self._cfg.boot_timeout_s
        if not rx.wait(rx.all_booted, deadline):
            missing = tuple(n for n, b in zip(self.node_ids, rx.bootup, strict=True) if not b)
            raise BootTimeout(missing, self._cfg.boot_timeout_s)
        for i, node_id in enumerate(self.node_ids):
            configure_drive(
                node_id,
                self._nodes[node_id].object_dictionary,
                self._bring_up_writes(int(self._limit_ma[i])),
                self._sdo_read,
                self._sdo_write,
            )
        self._state = DriverState.PRE_OPERATIONAL

    def _bring_up_writes(self, current_limit_ma: int) -> tuple[tuple[ObjectAddress, int, str], ...]:
        return (
            (
                OD_HEARTBEAT_PRODUCER_TIME_MS,
                self._bus_cfg.heartbeat_producer_time_ms,
                "0x1017 heartbeat producer time [ms]",
            ),
            (
                OD_TPDO2_TRANSMISSION_TYPE,
                self._bus_cfg.tpdo2_every_n_syncs,
                "0x1801:02 TPDO2 transmission type",
            ),
            (
                OD_COMMAND_WATCHDOG_TIME_MS,
                self._cfg.command_watchdog_time_ms,
                "0x2201 command watchdog time [ms]",
            ),
            (OD_CURRENT_LIMIT_MA, current_limit_ma, "0x2202 current limit [mA]"),
        )

    def _sdo_var(self, node_id: int, index: int, sub: int) -> Any:
        var = self._nodes[node_id].sdo.get_variable(index, sub)
        if var is None:
            raise SdoError(node_id, index, sub, f"object not in {self._eds_path.name}")
        return var

    def _sdo_read(self, node_id: int, index: int, sub: int) -> int:
        var = self._sdo_var(node_id, index, sub)
        try:
            return int(var.raw)
        except CanopenSdoError as exc:
            raise SdoError(node_id, index, sub, f"read: {exc}") from exc

    def _sdo_write(self, node_id: int, index: int, sub: int, value: int) -> None:
        var = self._sdo_var(node_id, index, sub)
        try:
            var.raw = value
        except CanopenSdoError as exc:
            raise SdoError(node_id, index, sub, f"write {value}: {exc}") from exc

    def sdo_read(
        self, node_id: SupportsIndex, index: SupportsIndex, subindex: SupportsIndex = 0
    ) -> int:
        """Read an integer object from a drive by SDO (any state after :meth:`connect`).

        ``node_id``, ``index`` and ``subindex`` are integers (numpy's included).

        The wait for the response reads the bus in this thread (lock-step: runs the
        idle hook), dispatching every other frame as usual, so this is safe between
        two cycles in every mode (it takes one SDO round trip).

        Raises:
            SdoError: timeout, abort, or the object is not in the EDS.
            BusError: the request could not be sent or the bus failed.
        """
        node, idx, sub = operator.index(node_id), operator.index(index), operator.index(subindex)
        self._require_node(node, "sdo_read")
        return self._sdo_read(node, idx, sub)

    def _require_node(self, node_id: int, op: str) -> None:
        if self._state in (DriverState.DISCONNECTED, DriverState.CLOSED):
            raise StateError(op, self._state.name, "connect() first")
        if node_id not in self._nodes:
            raise StateError(op, self._state.name, f"node {node_id} is not one of {self.node_ids}")

    def start(self) -> None:
        """NMT start every drive: PDOs flow from the next SYNC; power stages stay off."""
        self._require({DriverState.PRE_OPERATIONAL}, "start")
        self._rx.reset_for_start()
        for h in self._health.drives:
            h.missed_streak = 0
        self._tx_alive = bytearray(self._n)
        self._commands_cycle = -1
        self._sent_history.clear()
        self._faults = []
        for h in self._health.drives:
            h.missed_slow_streak = 0
        for node_id in self.node_ids:
            self._send(COB_ID_NMT, encode_nmt(NmtCommand.START, node_id))
        self._state = DriverState.OPERATIONAL

    def enable(self) -> FeedbackSet:
        """Run cycles of 0 mA through :data:`ENABLE_SEQUENCE` (shutdown, switch on, enable
        operation) until every drive reports operation enabled.

        Paced at the control rate by the clock. On success the state is ENABLED and the
        returned cycle's commands are the caller's to send (:meth:`send_commands`).

        Raises:
            EnableTimeout: not all drives enabled within ``driver.enable_timeout_s``
                (the arm is left STOPPED, 0 mA with enable off sent).
            DriveFault: a fault was detected meanwhile (state FAULT).
        """
        self._require(
            {DriverState.OPERATIONAL, DriverState.STOPPED},
            "enable",
            "use reenable() to clear the faults" if self._state is DriverState.FAULT else "",
        )
        clock = self._clock
        deadline = clock.now_s() + self._cfg.enable_timeout_s
        t_next = clock.now_s()
        step = 0
        while True:
            t_next += self.cycle_period_s
            fb = self._paced_collect(t_next)
            if fb.faults:
                raise fb.faults[0]
            ready = fb.fresh & fb.operation_enabled
            if bool(np.all(ready)):
                self._state = DriverState.ENABLED
                return fb.replace(state=DriverState.ENABLED)
            if clock.now_s() >= deadline:
                self._send_once(self._zero_list, 0)
                self._state = DriverState.STOPPED
                stuck = tuple(n for n, ok in zip(self.node_ids, ready, strict=True) if not ok)
                detail = "; ".join(
                    f"node {n}: fresh={bool(fb.fresh[i])} status=0x{int(fb.status[i]):X}"
                    for i, n in enumerate(self.node_ids)
                    if n in stuck
                )
                raise EnableTimeout(stuck, self._cfg.enable_timeout_s, detail)
            self._send_once(self._zero_list, ENABLE_SEQUENCE[step % len(ENABLE_SEQUENCE)])
            step += 1

    def bring_up(self) -> FeedbackSet:
        """connect (if needed), configure, start and enable: DISCONNECTED to ENABLED.

        Returns the first ENABLED cycle's feedback; its commands are the caller's to send.
        """
        if self._state is DriverState.DISCONNECTED:
            self.connect()
        self.configure()
        self.start()
        return self.enable()

    def reenable(self) -> FeedbackSet:
        """Clear latched faults and enable again: fault reset, then the enable sequence.

        When a drive lost its heartbeat, left the operational state or the bus
        failed, or when any drive no longer holds a value the bring-up wrote (read back
        by SDO: a drive that reset silently has its defaults back, e.g. a higher current
        limit and a longer watchdog), the drives are brought up again from NMT reset
        communication (SDO configuration included) before the fault reset.

        Raises:
            the errors of :meth:`configure` and :meth:`enable`.
        """
        self._require({DriverState.FAULT, DriverState.STOPPED, DriverState.OPERATIONAL}, "reenable")
        full = any(
            isinstance(f, BusError)
            or (
                isinstance(f, DriveFault)
                and f.reason in (FaultReason.HEARTBEAT_LOST, FaultReason.NMT_STATE)
            )
            for f in self._faults
        )
        if not full and not self._configuration_intact():
            full = True
            _log.warning("a drive lost its bring-up configuration: bringing the drives up again")
        if full:
            self.configure()
            self.start()
        self._faults = []
        self._state = DriverState.OPERATIONAL
        self._rx.events = []
        for h in self._health.drives:
            h.missed_streak = 0
            h.missed_slow_streak = 0
        fb = self._paced_collect(self._clock.now_s() + self.cycle_period_s)
        self._send_once(self._zero_list, int(ControlBit.FAULT_RESET))
        if fb.faults:
            raise fb.faults[0]
        return self.enable()

    def _configuration_intact(self) -> bool:
        """Every drive still holds what :meth:`configure` wrote (read back by SDO)."""
        for i, node_id in enumerate(self.node_ids):
            for (index, sub), value, _ in self._bring_up_writes(int(self._limit_ma[i])):
                try:
                    if self._sdo_read(node_id, index, sub) != value:
                        return False
                except SdoError:
                    return False
        return True

    # ------------------------------------------------------------------ the cycle

    def sync(self) -> None:
        """Start a cycle: send SYNC (the drives answer with TPDO1, TPDO2 when due).

        Frames still queued from earlier cycles are taken in first.

        Raises:
            StateError: not a cycling state, or the previous cycle was not collected.
            BusError: the SYNC could not be sent (the arm is stopped, state FAULT).
        """
        if self._state not in _CYCLING:
            self._require(CYCLING_STATES, "sync")
        rx = self._rx
        if rx.collecting:
            raise StateError("sync", self._state.name, "collect() the previous cycle first")
        if self._rx_failure is None:
            try:
                rx.drain()
            except BusError as exc:
                self._rx_failure = exc  # raised by collect, after the cycle is judged
        self._t_sync_s = self._clock.now_s()
        rx.begin_cycle(self._t_sync_s)
        self._t_sync_wall_s = time.perf_counter()
        self._send(COB_ID_SYNC, _SYNC)

    def collect(self, timeout_s: float | None = None) -> FeedbackSet:
        """Read this cycle's TPDO1 of every drive (and the TPDO2s due), then judge health.

        Args:
            timeout_s: real-time bound of the wait, counted from the SYNC [s]; default
                ``driver.feedback_timeout_s``. Ignored in lock-step (idle hook): there
                the wait ends when the device side has answered.

        Returns:
            The cycle's feedback. If this collect detects a fault (feedback lost for
            more than ``driver.max_missed_cycles`` cycles, heartbeat older than
            ``bus.heartbeat_consumer_time_ms``, EMCY, fault bit, drive disabled
            while enabled), the client has latched it, commanded 0 mA with enable
            off to every drive for this cycle and is in state FAULT.

        Raises:
            StateError: not a cycling state or no SYNC since the last collect.
            BusError: the receive path failed (the arm is stopped, state FAULT).
        """
        if self._state not in _CYCLING:
            self._require(CYCLING_STATES, "collect")
        rx = self._rx
        if not rx.collecting:
            raise StateError("collect", self._state.name, "sync() first")
        rx_failure, self._rx_failure = self._rx_failure, None
        if rx_failure is None:
            timeout = self.feedback_timeout_s if timeout_s is None else timeout_s
            try:
                rx.wait(self._cycle_complete, self._t_sync_wall_s + timeout)
                rx.drain()  # whatever else is already in (heartbeats, EMCY)
            except BusError as exc:
                rx_failure = exc
        now = self._clock.now_s()
        rx.collecting = False
        cycle = rx.cycle
        # The healthy cycle, the one nearly every collect ends with: every drive's TPDO1
        # fresh, no TPDO2 due or arrived, no event, no receive error, every heartbeat
        # younger than the consumer time and, while enabled, every status bit set saying
        # enabled without fault. judge_cycle finds nothing in such a cycle (each of its
        # checks is one of these conditions; test_driver_faults runs every fault both ways
        # and compares), so it is skipped, and so are the lists it would be handed. Anything
        # else takes the full path below.
        if (
            rx_failure is None
            and not rx.events
            and rx.fast_cycle.count(cycle) == self._n
            and cycle not in rx.slow_cycle
            and cycle not in rx.slow_due
            and now - rx.oldest_heartbeat_s <= self._consumer_s
            and (self._state is not _ENABLED or _HEALTHY_STATUS.issuperset(rx.status))
            and self._judge_shortcut
        ):
            if not self._streaks_zero:
                for h in self._health.drives:
                    h.missed_streak = 0
                self._streaks_zero = True
            self._health.bus.cycles += 1
            return self._feedback_set(cycle, now, self._all_fresh, self._none_fresh, False)
        fresh: list[bool] = []
        slow_fresh: list[bool] = []
        streaks: list[int] = []
        heartbeats_s: list[float] = []
        degraded = False
        slow_missed = False
        fast_cycle, slow_cycle, slow_due = rx.fast_cycle, rx.slow_cycle, rx.slow_due
        for i, h in enumerate(self._health.drives):
            if fast_cycle[i] == cycle:
                fresh.append(True)
                h.missed_streak = 0
            else:
                fresh.append(False)
                degraded = True
                h.missed_cycles += 1
                h.missed_streak += 1
                rx.lost_budget[i] += 1
            streaks.append(h.missed_streak)
            heartbeats_s.append(h.last_heartbeat_s)
            slow = slow_cycle[i] == cycle
            slow_fresh.append(slow)
            if not slow and slow_due[i] == cycle:
                h.missed_slow += 1
                h.missed_slow_streak += 1
                slow_due[i] = cycle + self._bus_cfg.tpdo2_every_n_syncs
                slow_missed = True
        self._streaks_zero = not degraded
        bus_health = self._health.bus
        bus_health.cycles += 1
        if degraded:
            bus_health.degraded_cycles += 1
        events = rx.events
        if events:
            rx.events = []
        status = rx.status
        applied: list[int | None] = []
        ranges: list[tuple[float, float]] = []
        history = self._sent_history
        if True in slow_fresh and len(history) == history.maxlen:
            currents = rx.slow_current
            applied = [currents[i] if slow_fresh[i] else None for i in range(self._n)]
            ranges = [(min(col), max(col)) for col in zip(*history, strict=True)]
        new: list[Fault] = []
        new += judge_cycle(
            node_ids=self.node_ids,
            now_s=now,
            last_heartbeat_s=heartbeats_s,
            heartbeat_consumer_time_ms=self._bus_cfg.heartbeat_consumer_time_ms,
            missed_streak=streaks,
            max_missed_cycles=self._cfg.max_missed_cycles,
            enabled=self._state is DriverState.ENABLED,
            fresh=fresh,
            status=status,
            events=events,
            missed_slow_streak=(  # a streak grows only in a cycle a TPDO2 was missed
                [h.missed_slow_streak for h in self._health.drives] if slow_missed else ()
            ),
            max_missed_slow=self._cfg.max_missed_slow,
            applied_current_ma=applied,
            commanded_range_ma=ranges,
            current_tolerance_ma=self._cfg.applied_current_tolerance_ma,
        )
        if rx_failure is not None:
            new.append(rx_failure)
        if new:
            self._latch(new)
        fb = self._feedback_set(cycle, now, fresh, slow_fresh, degraded)
        if rx_failure is not None:
            raise rx_failure
        return fb

    def _feedback_set(
        self,
        cycle: int,
        now: float,
        fresh: list[bool],
        slow_fresh: list[bool],
        degraded: bool,
    ) -> FeedbackSet:
        rx = self._rx
        latched: tuple[bool, ...] | None = None
        faults: tuple[Fault, ...] = ()
        if self._faults:
            faults = tuple(self._faults)
            nodes = {f.node_id for f in faults if isinstance(f, DriveFault)}
            latched = tuple(n in nodes for n in self.node_ids)
        # The cycle's own copies of the receiver's buffers (they change next cycle); the
        # arrays are made when the caller first reads them.
        fast, slow = rx.end_cycle()
        raw = _new_raw(  # RawFeedback(...) without its Python __new__
            RawFeedback,
            (
                fast[0],
                fast[1],
                fast[2],
                fast[3],
                slow[0],
                slow[1],
                fresh,
                slow_fresh,
                fast[4],
                self._rad_per_count,
                latched,
            ),
        )
        return FeedbackSet.from_raw(cycle, self._t_sync_s, now, self._state, raw, degraded, faults)

    def send_commands(self, current_ma: npt.ArrayLike) -> CommandReport:
        """Send this cycle's current setpoints, shape (n,) in joint order [mA].

        ``current_ma`` must be a numpy array of a real dtype (integer or floating) or a
        list or tuple of ``int`` / ``float`` (numpy's included), finite, of length n.
        In ENABLED, values are rounded to whole mA and clamped to each drive's
        current limit (flagged in the report and counted in health). In any other
        cycling state 0 mA is sent with the enable bit off. If the client already
        commanded this cycle (a fault detected in :meth:`collect` sent 0 mA),
        nothing more is sent and the report says what went out: only the first
        call of a cycle puts frames on the bus.

        Raises:
            CommandError: anything else (NaN, inf, the wrong shape, strings, numeric
                strings included, booleans, complex numbers, mappings, ragged or nested
                sequences, other objects); 0 mA was sent to every drive instead (enable
                bit unchanged) and the refusal is counted in health.
            StateError: not a cycling state.
            BusError: a frame could not be sent (the arm is stopped, state FAULT).
        """
        if self._state not in _CYCLING:
            self._require(CYCLING_STATES, "send_commands")
        if self._commands_cycle == self._rx.cycle:
            return self._last_report
        enabled = self._state is _ENABLED
        control = _RUN if enabled else 0
        currents = _real_values(current_ma, self._n)
        if isinstance(currents, str):
            self._health.bus.refused_commands += 1
            self._send_all(self._zero_list, control, applied=False)
            raise CommandError((), (), currents)
        # Rounded first, which also tells finite values (the common case) from NaN
        # (ValueError) and inf (OverflowError): only then is each value looked at.
        try:
            rounded = list(map(_round_half_even, currents))
        except (ValueError, OverflowError):
            self._health.bus.refused_commands += 1
            self._send_all(self._zero_list, control, applied=False)
            bad = [not math.isfinite(v) for v in currents]
            raise CommandError(
                tuple(n for n, b in zip(self.node_ids, bad, strict=True) if b),
                tuple(v for v, b in zip(currents, bad, strict=True) if b),
                "not a finite number",
            ) from None
        if not enabled:
            return self._send_all(self._zero_list, 0, applied=False)
        ordered = sorted(currents)  # smallest and largest in one call (min() + max() cost more)
        if -self._min_limit <= ordered[0] and ordered[-1] <= self._min_limit:
            # Within every drive's limit (the common case): nothing to clamp, the loop below
            # would round each value and flag none.
            return self._send_all(rounded, control)
        sent: list[int] = []
        clamped: list[bool] = []
        for value, limit in zip(currents, self._limit_list, strict=True):
            over = value > limit or value < -limit
            clamped.append(over)
            # round half to even, as np.rint; then within the limit
            sent.append(
                _round_half_even(limit if value > limit else -limit if value < -limit else value)
            )
        if True in clamped:
            self._health.bus.clamped_commands += clamped.count(True)
            return self._send_all(sent, control, clamped=np.array(clamped, dtype=bool))
        return self._send_all(sent, control)

    def stop(self) -> None:
        """Send 0 mA with the enable bit off for ``driver.stop_cycles`` paced cycles.

        The state becomes STOPPED (FAULT stays FAULT). Safe in any cycling state.
        """
        self._require(CYCLING_STATES, "stop")
        if self._state is not DriverState.FAULT:
            self._state = DriverState.STOPPED
        if self._rx.collecting:  # the caller stopped mid-cycle: finish it with 0 mA
            self.collect()
        self._send_once(self._zero_list, 0)
        t_next = self._clock.now_s()
        for _ in range(self._cfg.stop_cycles):
            t_next += self.cycle_period_s
            self._paced_collect(t_next)
            self._send_once(self._zero_list, 0)

    def shutdown(self) -> None:
        """Stop the arm (if cycling), put the drives in pre-operational, release the bus.

        Safe to call twice and from any state; a bus error while stopping is
        raised after the bus was released.
        """
        if self._state is DriverState.CLOSED:
            return
        error: DriverError | BusError | None = None
        try:
            if self._state in CYCLING_STATES and not any(
                isinstance(f, BusError) for f in self._faults
            ):
                self.stop()
                for node_id in self.node_ids:
                    self._send(COB_ID_NMT, encode_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, node_id))
        except (DriverError, BusError) as exc:
            error = exc
        finally:
            self._state = DriverState.CLOSED
            self._rx.idle = None
            if self._owns_bus and self._bus is not None:
                self._bus.shutdown()
        if error is not None:
            raise error

    # ------------------------------------------------------------------ internals: sending

    def _paced_collect(self, t_next_s: float) -> FeedbackSet:
        """Sleep until ``t_next_s`` by the clock, then sync and collect one cycle."""
        self._clock.sleep_until(t_next_s)
        self.sync()
        return self.collect()

    def _send_once(self, current_ma: list[int], control: int) -> None:
        """Command this cycle unless a fault detected in collect already sent 0 mA."""
        if self._commands_cycle != self._rx.cycle:
            self._send_all(current_ma, control, applied=False)

    def _send_all(
        self,
        current_ma: list[int],
        control: int,
        *,
        clamped: BoolArray | None = None,
        applied: bool = True,
    ) -> CommandReport:
        """One RPDO1 per drive (``current_ma`` [mA] in joint order); the cycle's report."""
        cycle = self._rx.cycle
        self._commands_cycle = cycle
        self._sent_history.append(current_ma)
        flags = self._no_clamp if clamped is None else clamped
        if current_ma is self._zero_list:
            report = CommandReport(cycle, self._zero_ma, control, flags, applied)
        else:
            report = CommandReport.from_sent(cycle, current_ma, control, flags, applied)
        self._last_report = report
        if self._tx_burst is None:
            raise StateError("send", self._state.name, "connect() first")
        # With taps each frame is tapped just before it goes out (a tap may act on it
        # first), as by _send_raw; else the cycle's frames go out in one burst.
        tx = self._tx_tapped if self._rx.taps else self._tx_burst
        alive = self._tx_alive
        cob_ids = self._cob_ids_command
        frames = encode_commands_values(cob_ids, self.node_ids, current_ma, control, alive)
        try:
            tx(cob_ids, frames)
        except FramesNotSent as exc:
            sent = exc.index
            # The alive counter advances only once the frame is out: a failed send must
            # not make the drive see a skipped counter on the stop command that follows.
            alive[:sent] = alive[:sent].translate(_NEXT_ALIVE)
            err = self._send_error(cob_ids[sent], exc.cause)
            self._on_bus_error(err)
            raise err from exc.cause
        self._tx_alive = alive.translate(_NEXT_ALIVE)
        return report

    def _send(self, cob_id: int, data: bytes) -> None:
        """Send one frame; a failure is a bus error that stops the arm while cycling."""
        try:
            self._send_raw(cob_id, data)
        except BusError as err:
            self._on_bus_error(err)
            raise

    def _send_raw(self, cob_id: int, data: bytes) -> None:
        """Send one frame (taps see it first); a failure raises BusError, nothing else."""
        tx = self._tx
        if tx is None:
            raise StateError("send", self._state.name, "connect() first")
        if self._rx.taps:
            self._tap_tx(cob_id, data)
        try:
            tx(cob_id, data)
        except can.CanError as exc:
            raise self._send_error(cob_id, exc) from exc

    def _tap_tx(self, cob_id: int, data: bytes) -> None:
        t = self._clock.now_s()
        for tap in self._rx.taps:
            tap(t, cob_id, data, False)

    def _send_tapped(self, cob_id: int, data: bytes) -> None:
        """Send one frame of a burst, the taps first (:attr:`_tx_tapped`)."""
        self._tap_tx(cob_id, data)
        self._tx(cob_id, data)  # type: ignore[misc]  # connected: checked by the caller

    def _send_error(self, cob_id: int, exc: BaseException) -> BusError:
        """A failed send, counted: the BusError that names it."""
        self._health.bus.bus_errors += 1
        return BusError(
            self._iface, self._channel, "send", f"{type(exc).__name__}: {exc}", frame_id=cob_id
        )

    def _sdo_notify(self, cob_id: int, data: bytearray, t_s: float) -> None:
        if self._network is not None:
            self._network.notify(cob_id, data, t_s)

    def _on_bus_error(self, err: BusError) -> None:
        """Latch a bus error and try to stop the arm (the drives' watchdogs are the backstop)."""
        if self._state in CYCLING_STATES:
            self._faults.append(err)
            self._state = DriverState.FAULT
            self._try_zero_all()

    def _try_zero_all(self) -> None:
        """0 mA, enable off, to every drive; frames that fail are counted, not retried."""
        if self._bus is None:
            return
        self._commands_cycle = self._rx.cycle
        self._sent_history.append(self._zero_list)
        self._last_report = CommandReport(
            self._rx.cycle, self._zero_ma, 0, self._no_clamp, applied=False
        )
        for i in range(self._n):
            try:
                self._send_raw(
                    self._cob_ids_command[i],
                    encode_command(self.node_ids[i], 0, 0, self._tx_alive[i]),
                )
            except BusError:
                pass  # counted in _send_raw
            else:
                self._tx_alive[i] = (self._tx_alive[i] + 1) & 0xF

    def _latch(self, new: Sequence[Fault]) -> None:
        known = {_fault_key(f) for f in self._faults}
        added = False
        for fault in new:
            key = _fault_key(fault)
            if key not in known:
                known.add(key)
                self._faults.append(fault)
                added = True
        if not added and self._state is DriverState.FAULT:
            return
        self._state = DriverState.FAULT
        if any(isinstance(f, BusError) for f in new):
            self._try_zero_all()
        else:
            self._send_all(self._zero_list, 0, applied=False)

    def _require(
        self, allowed: set[DriverState] | frozenset[DriverState], op: str, hint: str = ""
    ) -> None:
        if self._state not in allowed:
            raise StateError(op, self._state.name, hint)


_new_raw = tuple.__new__

_NEXT_ALIVE = bytes(NEXT_ALIVE) * (256 // ALIVE_MODULO)
"""``bytearray.translate`` table: each RPDO1 alive counter [0..15] to the next one."""

_ENABLED = DriverState.ENABLED
"""(A module constant: the per-cycle checks compare with it, no class attribute lookup.)"""
_CYCLING = (_ENABLED, *sorted(CYCLING_STATES - {_ENABLED}, key=str))
"""CYCLING_STATES as a tuple for the per-cycle checks (identity tests, no enum hashing)."""

_HEALTHY_STATUS = frozenset(
    bits for bits in range(16) if bits & StatusBit.OPERATION_ENABLED and not bits & StatusBit.FAULT
)
"""TPDO1 status values :func:`judge_cycle` finds nothing in while enabled (4 bits)."""

_round_half_even = float.__round__
"""``round`` of a float (half to even, as ``np.rint``), called as the method itself: the
builtin looks ``__round__`` up on every call, which costs more than the rounding."""

_REAL_DTYPE_KINDS = frozenset("fiu")
"""numpy dtype kinds of a current command: floating, signed and unsigned integer."""


def _real_values(current_ma: object, n: int) -> list[float] | str:
    """``current_ma`` as ``n`` Python floats [mA], or why it is no real command of shape (n,).

    Finiteness is the caller's check (it names the drives). Nothing is converted from
    text: ``"1500"`` is refused like ``"abc"``; ``True`` is no current either. Floats
    always (an integer array's too), so the caller rounds them with
    :data:`_round_half_even` (every integer current a drive takes is exact in a float).
    """
    if isinstance(current_ma, np.ndarray):
        kind = current_ma.dtype.kind
        if kind not in _REAL_DTYPE_KINDS:
            return f"expected real numbers, got an array of dtype {current_ma.dtype}"
        if current_ma.shape != (n,):
            return f"expected shape ({n},), got {current_ma.shape}"
        if kind != "f":
            current_ma = current_ma.astype(np.float64)
        values: list[float] = current_ma.tolist()
        return values
    if not isinstance(current_ma, (list, tuple)):
        return (
            f"expected a numpy array or a list/tuple of {n} real numbers,"
            f" got {type(current_ma).__name__}"
        )
    if len(current_ma) != n:
        return f"expected shape ({n},), got a {type(current_ma).__name__} of {len(current_ma)}"
    if [*map(type, current_ma)].count(float) == n:  # all Python floats (a controller's):
        return [*current_ma]  # what the loop below returns for them
    out: list[float] = []
    for k, value in enumerate(current_ma):
        kind = type(value)
        if not (
            kind is float
            or kind is int
            or (isinstance(value, np.generic) and value.dtype.kind in _REAL_DTYPE_KINDS)
        ):
            return f"entry {k} is {kind.__name__} {value!r}, not a real number"
        try:
            out.append(float(value))
        except OverflowError:
            return f"entry {k} = {value!r} is too large"
    return out


def _fault_key(fault: Fault) -> tuple[object, ...]:
    if isinstance(fault, DriveFault):
        return ("drive", fault.node_id, fault.reason)
    return ("bus", fault.operation)


__all__ = ["ENABLE_SEQUENCE", "DriveClient"]
