"""The master side of the BERT II drive bus: bring-up, the SYNC cycle, faults.

States (:class:`DriverState`)::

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
the drives' command watchdogs fed while the arm is stopped.

One reader of the bus
---------------------
The client uses ``canopen.Network`` for the SDO phase (identity checks and
writes, against ``drivers/bert2_drive.eds``). Its ``can.Notifier`` thread is
the **only** reader of the bus, for the whole session. The client puts its own
listener first in that notifier: every frame is classified by COB-ID and
dispatched as it arrives (TPDO1, TPDO2, EMCY and heartbeat into the client's
state and health counters, SDO responses on to canopen's SDO client), whether
or not a cycle is being collected, so nothing is dropped while waiting for
one id. :meth:`collect` waits on a condition variable that the listener
notifies when the cycle's last expected frame is in. The cost is one thread
hand-off per cycle (notifier thread -> caller): median ~0.2 ms, p99 ~1.2 ms on
the shared 2-core test machine with the virtual bus. In exchange SDO keeps
working at any time (re-configuring a drive after a heartbeat loss needs no
second reader) and heartbeats are time-stamped when they arrive, not when the
loop next looks.

Time
----
Ages, deadlines (heartbeat consumer time, enable timeout) and the pacing of
the client's own loops (enable, stop, re-enable) use the injected
:class:`~berthil.clock.Clock`. The one exception is the *wait* for frames in
:meth:`collect` and for the boot-up: a thread blocked on I/O can only be woken
by the OS, so ``timeout_s`` there is a real-time bound; a
:class:`~berthil.clock.ManualClock` therefore still sees every frame that
arrives and every age it asserts is exact.

Frame checks
------------
Every received frame is checked for length, E2E CRC-8, reserved bits and
alive counter (:mod:`berthil.protocol.codec`); a failing frame is counted per
:class:`~berthil.driver.health.RejectReason` and never reaches the state. A
skipped alive counter is accepted only when it skips no more frames than the
client already knows are lost (cycles in which nothing valid arrived from that
drive), as AUTOSAR E2E profile 11 does with its "OK, some lost" status; any
other skip, and every repeated counter, is rejected. The client's own RPDO1
counter advances only when a frame was sent, so a failed send never makes the
stop command after it look skipped to the drive.

Cycle membership
----------------
The bus has no SYNC counter, so a TPDO1 belongs to the cycle during whose
collect it arrives; one that arrives after its collect gave up is taken into
the state (if valid) and counted as late, and the cycle stays degraded. TPDO2
phase is learnt: after a drive's first TPDO2 the client expects the next one
``bus.tpdo2_every_n_syncs`` SYNCs later and waits for it in that cycle.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any, TypeVar

import can
import canopen
import numpy as np
import numpy.typing as npt
from canopen.sdo.exceptions import SdoError as CanopenSdoError

from berthil.clock import Clock, MonotonicClock
from berthil.config.driver_schema import DriverConfig
from berthil.config.schema import BusConfig
from berthil.driver.bus import configured_bus_load, describe_bus, open_bus
from berthil.driver.errors import (
    BootTimeout,
    BusError,
    CommandError,
    DeviceMismatch,
    DriveFault,
    DriverError,
    EnableTimeout,
    FaultReason,
    SdoError,
    StateError,
)
from berthil.driver.health import HealthMonitor, HealthSnapshot, RejectReason
from berthil.drives import DriveSet
from berthil.errors import ConfigError, ProtocolError
from berthil.paths import resolve
from berthil.protocol.codec import (
    CURRENT_MA_VALID,
    DLC_EMCY,
    DLC_FEEDBACK_FAST,
    DLC_FEEDBACK_SLOW,
    DLC_HEARTBEAT,
    AliveCounterCheck,
    ControlBit,
    NmtCommand,
    NmtState,
    StatusBit,
    decode_emcy,
    decode_feedback_fast,
    decode_feedback_slow,
    decode_heartbeat,
    emcy_name,
    encode_command,
    encode_nmt,
    encode_sync,
)
from berthil.protocol.crc import CRC8_RESIDUE, crc8_update, e2e_seed_for_cob_id
from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_NMT,
    COB_ID_RPDO1_BASE,
    COB_ID_SDO_REQUEST_BASE,
    COB_ID_SDO_RESPONSE_BASE,
    COB_ID_SYNC,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
)

_log = logging.getLogger(__name__)
_F = TypeVar("_F")

if TYPE_CHECKING:
    from berthil.config.schema import BerthilConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Objects of drivers/bert2_drive.eds the bring-up reads or writes.
OD_DEVICE_TYPE = (0x1000, 0)
OD_VENDOR_ID = (0x1018, 1)
OD_PRODUCT_CODE = (0x1018, 2)
OD_HEARTBEAT_PRODUCER_TIME_MS = (0x1017, 0)
OD_TPDO2_TRANSMISSION_TYPE = (0x1801, 2)
OD_COMMAND_WATCHDOG_TIME_MS = (0x2201, 0)
OD_CURRENT_LIMIT_MA = (0x2202, 0)
_BRING_UP_OBJECTS = (
    OD_DEVICE_TYPE,
    OD_VENDOR_ID,
    OD_PRODUCT_CODE,
    OD_HEARTBEAT_PRODUCER_TIME_MS,
    OD_TPDO2_TRANSMISSION_TYPE,
    OD_COMMAND_WATCHDOG_TIME_MS,
    OD_CURRENT_LIMIT_MA,
)

NOTIFIER_CYCLE_S = 0.05
"""Longest idle wait of the notifier thread: bounds how long shutdown() takes [s]."""
_RX_ERROR_BACKOFF_S = 0.01
"""Pause of the notifier thread after a receive error, so a dead bus cannot spin [s]."""

_KIND_FAST = 0
_KIND_SLOW = 1
_KIND_EMCY = 2
_KIND_HEARTBEAT = 3
_KIND_SDO = 4


class DriverState(Enum):
    """Where the client is in its life cycle (see the module docstring)."""

    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    CONFIGURING = "configuring"
    PRE_OPERATIONAL = "pre_operational"
    OPERATIONAL = "operational"
    ENABLED = "enabled"
    STOPPED = "stopped"
    FAULT = "fault"
    CLOSED = "closed"


CYCLING_STATES = frozenset(
    {DriverState.OPERATIONAL, DriverState.ENABLED, DriverState.STOPPED, DriverState.FAULT}
)
"""States in which SYNC and PDOs flow."""


@dataclass(frozen=True, slots=True)
class FeedbackSet:
    """One cycle's feedback from all drives; arrays have shape (n,) in joint order.

    A drive whose TPDO1 did not arrive (valid) in this cycle keeps its last
    values (``fresh[i]`` False, "held") and the set is ``degraded``.
    """

    cycle: int
    """Index of the cycle, +1 per SYNC."""
    t_sync_s: float
    """Clock time the SYNC was sent [s]."""
    t_s: float
    """Clock time the set was collected [s]."""
    state: DriverState
    """Client state after this collect."""
    q_rad: FloatArray
    """Joint positions [rad]."""
    v_rad_s: FloatArray
    """Joint velocities [rad/s]."""
    bridge_counts: IntArray
    """Raw strain-gauge bridge readings [ADC counts] (not torques: calibrate first)."""
    applied_current_ma: IntArray
    """Current applied by each drive, from its last TPDO2 [mA]."""
    statusword: IntArray
    """CiA 402 statusword, from the last TPDO2."""
    status: IntArray
    """TPDO1 status bits, see :class:`~berthil.protocol.codec.StatusBit`."""
    operation_enabled: BoolArray
    drive_fault: BoolArray
    """TPDO1 fault bit, or a fault the client latched for that drive."""
    current_limit_active: BoolArray
    watchdog_expired: BoolArray
    fresh: BoolArray
    """A valid TPDO1 arrived in this cycle."""
    slow_fresh: BoolArray
    """A valid TPDO2 arrived in this cycle."""
    age_s: FloatArray
    """Age of each drive's last valid TPDO1 at ``t_s`` [s] (NaN before the first)."""
    degraded: bool
    """At least one drive's feedback is held."""
    faults: tuple[DriverError, ...]
    """Latched faults (empty unless ``state`` is FAULT)."""

    @property
    def held(self) -> BoolArray:
        """Drives whose values were held from an earlier cycle."""
        return ~self.fresh

    @property
    def ok(self) -> bool:
        """Enabled, no fault, every drive fresh: the controller may act on this set."""
        return self.state is DriverState.ENABLED and not self.degraded


@dataclass(frozen=True, slots=True)
class CommandReport:
    """What :meth:`DriveClient.send_commands` put on the wire; arrays of shape (n,)."""

    cycle: int
    current_ma: IntArray
    """Setpoints sent [mA]."""
    control: int
    """Control bits sent to every drive (:class:`~berthil.protocol.codec.ControlBit`)."""
    clamped: BoolArray
    """Entries clamped to the drive's current limit."""
    applied: bool
    """False when the state forced 0 mA with the enable bit off (not ENABLED)."""


class _RxListener(can.Listener):
    """Hands every frame of the notifier thread to the client; must never raise."""

    def __init__(self, client: DriveClient) -> None:
        self._client = client

    def on_message_received(self, msg: can.Message) -> None:
        self._client._on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self._client._on_rx_error(exc)

    def stop(self) -> None:
        """Nothing to release: the client owns the state."""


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
        self._od_check()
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
        n = len(self.node_ids)
        self._n = n
        self._limit_ma: FloatArray = np.minimum(
            drives.current_limit_ma, float(CURRENT_MA_VALID)
        ).astype(np.float64)
        self._consumer_s = bus_cfg.heartbeat_consumer_time_ms / 1000.0
        self._tpdo2_n = bus_cfg.tpdo2_every_n_syncs

        self._bus: can.BusABC | None = bus
        self._owns_bus = bus is None
        self._iface: str | None = bus_cfg.interface
        self._channel: str | None = bus_cfg.channel
        if bus is not None:
            self._iface, self._channel = describe_bus(bus)
        self._network: canopen.Network | None = None
        self._nodes: dict[int, canopen.RemoteNode] = {}
        self._listener = _RxListener(self)
        self._rx_backoff = threading.Event()
        self._lookup: dict[int, tuple[int, int]] = {}
        for i, node_id in enumerate(self.node_ids):
            self._lookup[COB_ID_TPDO1_BASE + node_id] = (_KIND_FAST, i)
            self._lookup[COB_ID_TPDO2_BASE + node_id] = (_KIND_SLOW, i)
            self._lookup[COB_ID_EMCY_BASE + node_id] = (_KIND_EMCY, i)
            self._lookup[COB_ID_HEARTBEAT_BASE + node_id] = (_KIND_HEARTBEAT, i)
            self._lookup[COB_ID_SDO_RESPONSE_BASE + node_id] = (_KIND_SDO, i)

        # Shared with the notifier thread, guarded by _lock.
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._health = HealthMonitor(self.node_ids)
        self._pos = [0] * n
        self._vel = [0] * n
        self._bridge = [0] * n
        self._status = [0] * n
        self._fast_cycle = [-1] * n
        self._fast_rx_s = [math.nan] * n
        self._fast_check = [AliveCounterCheck() for _ in range(n)]
        self._lost_budget = [0] * n
        self._slow_current = [0] * n
        self._statusword = [0] * n
        self._slow_cycle = [-1] * n
        self._slow_due: list[int | None] = [None] * n
        self._slow_check = [AliveCounterCheck() for _ in range(n)]
        self._pending_fast = 0
        self._pending_slow = 0
        self._cycle = 0
        self._collected = True
        self._bootup = [False] * n
        self._nmt_started = False
        self._hb_operational = [False] * n
        self._events: list[DriverError] = []
        self._rx_failure: DriverError | None = None

        # Caller thread only.
        self._state = DriverState.DISCONNECTED
        self._faults: list[DriverError] = []
        self._cob_ids_command = tuple(COB_ID_RPDO1_BASE + node_id for node_id in self.node_ids)
        self._tx_alive = [0] * n
        """Next RPDO1 alive counter per drive; advanced only when the frame was sent."""
        self._t_sync_s = math.nan
        self._commands_cycle = -1
        self._zero_ma = np.zeros(n, dtype=np.int64)
        self._zero_ma.setflags(write=False)  # shared by every zero CommandReport
        self._no_clamp = np.zeros(n, dtype=bool)
        self._no_clamp.setflags(write=False)
        self._last_report = CommandReport(0, self._zero_ma, 0, self._no_clamp, applied=False)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_config(
        cls, cfg: BerthilConfig, *, clock: Clock | None = None, bus: can.BusABC | None = None
    ) -> DriveClient:
        """A client for the whole berthil config (drive parameters from ``drives.params_path``)."""
        drives = DriveSet.load(resolve(cfg.drives.params_path))
        return cls(cfg.bus, cfg.driver, drives, clock=clock, bus=bus)

    def _od_check(self) -> None:
        if not self._eds_path.is_file():
            raise ConfigError("driver", "driver.eds_path", f"no such file: {self._eds_path}")
        od = canopen.import_od(str(self._eds_path), node_id=1)
        for index, sub in _BRING_UP_OBJECTS:
            if od.get_variable(index, sub) is None:
                raise ConfigError(
                    str(self._eds_path),
                    "driver.eds_path",
                    f"object 0x{index:04X}:{sub:02X} needed for the bring-up is missing",
                )

    # ------------------------------------------------------------------ properties

    @property
    def state(self) -> DriverState:
        return self._state

    @property
    def faults(self) -> tuple[DriverError, ...]:
        """Latched faults, oldest first (empty unless the state is FAULT)."""
        return tuple(self._faults)

    @property
    def bus(self) -> can.BusABC | None:
        """The python-can bus (``None`` before :meth:`connect`)."""
        return self._bus

    @property
    def current_limit_ma(self) -> FloatArray:
        """Per-joint current limit applied by :meth:`send_commands` [mA], shape (n,)."""
        limit: FloatArray = self._limit_ma.copy()
        return limit

    def health(self) -> HealthSnapshot:
        """Counters and ages at the clock's current time."""
        with self._lock:
            return self._health.snapshot(self._clock.now_s())

    def __enter__(self) -> DriveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ bring-up

    def connect(self) -> None:
        """Open the bus (unless one was given), start the notifier, attach the drives' ODs."""
        self._require({DriverState.DISCONNECTED}, "connect")
        if self._bus is None:
            self._bus = open_bus(self._bus_cfg)
            self._iface, self._channel = describe_bus(self._bus)
        try:
            network = canopen.Network(self._bus)
            network.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
            listeners: list[Any] = network.listeners  # first: the cycle's latency
            listeners.insert(0, self._listener)
            for node_id in self.node_ids:
                node = canopen.RemoteNode(node_id, str(self._eds_path))
                node.sdo.RESPONSE_TIMEOUT = self._cfg.sdo_timeout_s
                network.add_node(node)
                self._nodes[node_id] = node
            network.connect()
        except BaseException:
            if self._owns_bus and self._bus is not None:
                self._bus.shutdown()
                self._bus = None
            raise
        self._network = network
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
        with self._lock:
            self._nmt_started = False
            self._bootup = [False] * self._n
        for node_id in self.node_ids:
            self._send(COB_ID_NMT, encode_nmt(NmtCommand.RESET_COMMUNICATION, node_id))
        with self._cond:
            booted = self._cond.wait_for(lambda: all(self._bootup), self._cfg.boot_timeout_s)
            missing = tuple(n for n, b in zip(self.node_ids, self._bootup, strict=True) if not b)
        if not booted:
            raise BootTimeout(missing, self._cfg.boot_timeout_s)
        for i, node_id in enumerate(self.node_ids):
            self._configure_node(node_id, int(self._limit_ma[i]))
        self._state = DriverState.PRE_OPERATIONAL

    def _configure_node(self, node_id: int, current_limit_ma: int) -> None:
        od = self._nodes[node_id].object_dictionary
        for (index, sub), what in (
            (OD_DEVICE_TYPE, "0x1000 device type"),
            (OD_VENDOR_ID, "0x1018:01 vendor id"),
            (OD_PRODUCT_CODE, "0x1018:02 product code"),
        ):
            entry: Any = od.get_variable(index, sub)  # present: checked in __init__
            expected = int(entry.default)
            actual = self._sdo_read(node_id, index, sub)
            if actual != expected:
                raise DeviceMismatch(node_id, what, expected, actual)
        for (index, sub), value, what in (
            (
                OD_HEARTBEAT_PRODUCER_TIME_MS,
                self._bus_cfg.heartbeat_producer_time_ms,
                "0x1017 heartbeat producer time [ms]",
            ),
            (OD_TPDO2_TRANSMISSION_TYPE, self._tpdo2_n, "0x1801:02 TPDO2 transmission type"),
            (
                OD_COMMAND_WATCHDOG_TIME_MS,
                self._cfg.command_watchdog_time_ms,
                "0x2201 command watchdog time [ms]",
            ),
            (OD_CURRENT_LIMIT_MA, current_limit_ma, "0x2202 current limit [mA]"),
        ):
            self._sdo_write(node_id, index, sub, value)
            actual = self._sdo_read(node_id, index, sub)
            if actual != value:
                raise DeviceMismatch(node_id, f"{what} read back", value, actual)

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
        except can.CanError as exc:
            raise self._bus_error("send", exc, COB_ID_SDO_REQUEST_BASE + node_id) from exc

    def _sdo_write(self, node_id: int, index: int, sub: int, value: int) -> None:
        var = self._sdo_var(node_id, index, sub)
        try:
            var.raw = value
        except CanopenSdoError as exc:
            raise SdoError(node_id, index, sub, f"write {value}: {exc}") from exc
        except can.CanError as exc:
            raise self._bus_error("send", exc, COB_ID_SDO_REQUEST_BASE + node_id) from exc

    def sdo_read(self, node_id: int, index: int, subindex: int = 0) -> int:
        """Read an integer object from a drive by SDO (any state after :meth:`connect`).

        SDO responses are dispatched by the notifier while cycles run, so this is
        safe between two cycles (it blocks the caller for one SDO round trip).

        Raises:
            SdoError: timeout, abort, or the object is not in the EDS.
            BusError: the request could not be sent.
        """
        self._require_node(node_id, "sdo_read")
        return self._sdo_read(node_id, index, subindex)

    def _require_node(self, node_id: int, op: str) -> None:
        if self._state in (DriverState.DISCONNECTED, DriverState.CLOSED):
            raise StateError(op, self._state.name, "connect() first")
        if node_id not in self._nodes:
            raise StateError(op, self._state.name, f"node {node_id} is not one of {self.node_ids}")

    def start(self) -> None:
        """NMT start every drive: PDOs flow from the next SYNC; power stages stay off."""
        self._require({DriverState.PRE_OPERATIONAL}, "start")
        with self._lock:
            for check in (*self._fast_check, *self._slow_check):
                check.reset()
            n = self._n
            self._fast_cycle = [-1] * n
            self._slow_cycle = [-1] * n
            self._slow_due = [None] * n
            self._lost_budget = [0] * n
            self._hb_operational = [False] * n
            for h in self._health.drives:
                h.missed_streak = 0
            self._cycle = 0
            self._collected = True
            self._events = []
            self._nmt_started = True
        self._tx_alive = [0] * self._n
        self._commands_cycle = -1
        self._faults = []
        for node_id in self.node_ids:
            self._send(COB_ID_NMT, encode_nmt(NmtCommand.START, node_id))
        self._state = DriverState.OPERATIONAL

    def enable(self) -> FeedbackSet:
        """Run cycles with the enable bit and 0 mA until every drive reports operation enabled.

        Paced at the control rate by the clock. On success the state is ENABLED.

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
        enable = int(ControlBit.ENABLE_OPERATION)
        while True:
            t_next += self.cycle_period_s
            fb = self._paced_collect(t_next)
            if fb.faults:
                raise fb.faults[0]
            ready = fb.fresh & fb.operation_enabled
            if bool(np.all(ready)):
                self._state = DriverState.ENABLED
                self._send_once(self._zero_ma, enable)
                return fb
            if clock.now_s() >= deadline:
                self._send_once(self._zero_ma, 0)
                self._state = DriverState.STOPPED
                stuck = tuple(n for n, ok in zip(self.node_ids, ready, strict=True) if not ok)
                detail = "; ".join(
                    f"node {n}: fresh={bool(fb.fresh[i])} status=0x{int(fb.status[i]):X}"
                    for i, n in enumerate(self.node_ids)
                    if n in stuck
                )
                raise EnableTimeout(stuck, self._cfg.enable_timeout_s, detail)
            self._send_once(self._zero_ma, enable)

    def bring_up(self) -> FeedbackSet:
        """connect (if needed), configure, start and enable: DISCONNECTED to ENABLED."""
        if self._state is DriverState.DISCONNECTED:
            self.connect()
        self.configure()
        self.start()
        return self.enable()

    def reenable(self) -> FeedbackSet:
        """Clear latched faults and enable again: fault reset, then the enable sequence.

        When a drive lost its heartbeat, left the operational state or the bus
        failed, the drives are brought up again from NMT reset communication
        (SDO configuration included) before the fault reset.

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
        if full:
            self.configure()
            self.start()
        self._faults = []
        self._state = DriverState.OPERATIONAL
        with self._lock:
            self._events = []
            for h in self._health.drives:
                h.missed_streak = 0
        fb = self._paced_collect(self._clock.now_s() + self.cycle_period_s)
        self._send_once(self._zero_ma, int(ControlBit.FAULT_RESET))
        if fb.faults:
            raise fb.faults[0]
        return self.enable()

    # ------------------------------------------------------------------ the cycle

    def sync(self) -> None:
        """Start a cycle: send SYNC (the drives answer with TPDO1, TPDO2 when due).

        Raises:
            StateError: not a cycling state, or the previous cycle was not collected.
            BusError: the SYNC could not be sent (the arm is stopped, state FAULT).
        """
        self._require(CYCLING_STATES, "sync")
        with self._lock:
            if not self._collected:
                raise StateError("sync", self._state.name, "collect() the previous cycle first")
            self._cycle += 1
            cycle = self._cycle
            self._collected = False
            self._pending_fast = self._n
            self._pending_slow = sum(1 for due in self._slow_due if due == cycle)
            self._t_sync_s = self._clock.now_s()
        self._send(COB_ID_SYNC, encode_sync())

    def collect(self, timeout_s: float | None = None) -> FeedbackSet:
        """Wait for this cycle's TPDO1 of every drive (and the TPDO2s due), then judge health.

        Args:
            timeout_s: real-time bound of the wait [s]; default ``driver.feedback_timeout_s``.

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
        self._require(CYCLING_STATES, "collect")
        timeout = self._cfg.feedback_timeout_s if timeout_s is None else timeout_s
        with self._cond:
            if self._collected:
                raise StateError("collect", self._state.name, "sync() first")
            self._cond.wait_for(self._cycle_complete, timeout)
            now = self._clock.now_s()
            self._collected = True
            cycle = self._cycle
            fresh = [c == cycle for c in self._fast_cycle]
            slow_fresh = [c == cycle for c in self._slow_cycle]
            degraded = not all(fresh)
            lost_streaks: list[int] = []
            for i, h in enumerate(self._health.drives):
                if fresh[i]:
                    h.missed_streak = 0
                else:
                    h.missed_cycles += 1
                    h.missed_streak += 1
                    self._lost_budget[i] += 1
                lost_streaks.append(h.missed_streak)
                if self._slow_due[i] == cycle and not slow_fresh[i]:
                    h.missed_slow += 1
                    self._slow_due[i] = cycle + self._tpdo2_n
            self._health.bus.cycles += 1
            if degraded:
                self._health.bus.degraded_cycles += 1
            hb_s = [h.last_heartbeat_s for h in self._health.drives]
            events, self._events = self._events, []
            rx_failure, self._rx_failure = self._rx_failure, None
            pos = np.array(self._pos, dtype=np.float64)
            vel = np.array(self._vel, dtype=np.float64)
            bridge = np.array(self._bridge, dtype=np.int64)
            status = np.array(self._status, dtype=np.int64)
            slow_current = np.array(self._slow_current, dtype=np.int64)
            statusword = np.array(self._statusword, dtype=np.int64)
            age = now - np.array(self._fast_rx_s, dtype=np.float64)
        fresh_a = np.array(fresh, dtype=bool)
        op_enabled = (status & int(StatusBit.OPERATION_ENABLED)) != 0
        fault_bit = (status & int(StatusBit.FAULT)) != 0

        new: list[DriverError] = list(events)
        for i, node_id in enumerate(self.node_ids):
            hb_age = now - hb_s[i]
            if not hb_age <= self._consumer_s:  # NaN (never) counts as lost
                new.append(
                    DriveFault(
                        node_id,
                        FaultReason.HEARTBEAT_LOST,
                        f"last heartbeat {hb_age:.3f} s ago, consumer time"
                        f" {self._bus_cfg.heartbeat_consumer_time_ms} ms",
                        t_s=now,
                    )
                )
            if lost_streaks[i] > self._cfg.max_missed_cycles:
                new.append(
                    DriveFault(
                        node_id,
                        FaultReason.FEEDBACK_LOST,
                        f"no valid TPDO1 for {lost_streaks[i]} consecutive cycles"
                        f" (max_missed_cycles {self._cfg.max_missed_cycles})",
                        t_s=now,
                    )
                )
            if self._state is DriverState.ENABLED and fresh[i]:
                if fault_bit[i]:
                    new.append(
                        DriveFault(node_id, FaultReason.DRIVE_FAULT, "TPDO1 reports fault", t_s=now)
                    )
                elif not op_enabled[i]:
                    wd = (
                        " (command watchdog expired)"
                        if status[i] & StatusBit.WATCHDOG_EXPIRED
                        else ""
                    )
                    new.append(
                        DriveFault(
                            node_id,
                            FaultReason.DISABLED,
                            f"operation enabled dropped while the arm was enabled{wd}",
                            t_s=now,
                        )
                    )
        if rx_failure is not None:
            new.append(rx_failure)
        if new:
            self._latch(new)
        latched = {f.node_id for f in self._faults if isinstance(f, DriveFault)}
        drive_fault = fault_bit | np.array([n in latched for n in self.node_ids], dtype=bool)
        fb = FeedbackSet(
            cycle=cycle,
            t_sync_s=self._t_sync_s,
            t_s=now,
            state=self._state,
            q_rad=self._drives.counts_to_rad(pos),
            v_rad_s=vel * 1e-3,
            bridge_counts=bridge,
            applied_current_ma=slow_current,
            statusword=statusword,
            status=status,
            operation_enabled=op_enabled,
            drive_fault=drive_fault,
            current_limit_active=(status & int(StatusBit.CURRENT_LIMIT_ACTIVE)) != 0,
            watchdog_expired=(status & int(StatusBit.WATCHDOG_EXPIRED)) != 0,
            fresh=fresh_a,
            slow_fresh=np.array(slow_fresh, dtype=bool),
            age_s=age,
            degraded=degraded,
            faults=tuple(self._faults),
        )
        if rx_failure is not None:
            raise rx_failure
        return fb

    def _cycle_complete(self) -> bool:
        return (self._pending_fast <= 0 and self._pending_slow <= 0) or (
            self._rx_failure is not None
        )

    def send_commands(self, current_ma: npt.ArrayLike) -> CommandReport:
        """Send this cycle's current setpoints, shape (n,) in joint order [mA].

        In ENABLED, values are rounded to whole mA and clamped to each drive's
        current limit (flagged in the report and counted in health). In any other
        cycling state 0 mA is sent with the enable bit off. If the client already
        commanded this cycle (a fault detected in :meth:`collect` sent 0 mA),
        nothing more is sent and the report says what went out: only the first
        call of a cycle puts frames on the bus.

        Raises:
            CommandError: NaN, inf or the wrong shape; 0 mA was sent to every
                drive instead (enable bit unchanged).
            StateError: not a cycling state.
            BusError: a frame could not be sent (the arm is stopped, state FAULT).
        """
        self._require(CYCLING_STATES, "send_commands")
        if self._commands_cycle == self._cycle:
            return self._last_report
        enabled = self._state is DriverState.ENABLED
        control = int(ControlBit.ENABLE_OPERATION) if enabled else 0
        values = np.asarray(current_ma, dtype=np.float64)
        if values.shape != (self._n,):
            self._send_all(self._zero_ma, control, applied=False)
            raise CommandError((), (), f"expected shape ({self._n},), got {values.shape}")
        bad = ~np.isfinite(values)
        if bool(bad.any()):
            with self._lock:
                self._health.bus.refused_commands += 1
            self._send_all(self._zero_ma, control, applied=False)
            raise CommandError(
                tuple(n for n, b in zip(self.node_ids, bad, strict=True) if b),
                tuple(float(v) for v in values[bad]),
                "not a finite number",
            )
        if not enabled:
            return self._send_all(self._zero_ma, 0, applied=False)
        limit = self._limit_ma
        clamped = np.abs(values) > limit
        sent = np.rint(np.clip(values, -limit, limit)).astype(np.int64)
        if bool(clamped.any()):
            with self._lock:
                self._health.bus.clamped_commands += int(clamped.sum())
        return self._send_all(sent, control, clamped=clamped)

    def stop(self) -> None:
        """Send 0 mA with the enable bit off for ``driver.stop_cycles`` paced cycles.

        The state becomes STOPPED (FAULT stays FAULT). Safe in any cycling state.
        """
        self._require(CYCLING_STATES, "stop")
        if self._state is not DriverState.FAULT:
            self._state = DriverState.STOPPED
        if not self._collected:  # the caller stopped mid-cycle: finish it with 0 mA
            self.collect()
            self._send_once(self._zero_ma, 0)
        t_next = self._clock.now_s()
        for _ in range(self._cfg.stop_cycles):
            t_next += self.cycle_period_s
            self._paced_collect(t_next)
            self._send_once(self._zero_ma, 0)

    def shutdown(self) -> None:
        """Stop the arm (if cycling), put the drives in pre-operational, release the bus.

        Safe to call twice and from any state; a bus error while stopping is
        raised after the bus was released.
        """
        if self._state is DriverState.CLOSED:
            return
        error: DriverError | None = None
        try:
            if self._state in CYCLING_STATES and not any(
                isinstance(f, BusError) for f in self._faults
            ):
                self.stop()
                for node_id in self.node_ids:
                    self._send(COB_ID_NMT, encode_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, node_id))
        except DriverError as exc:
            error = exc
        finally:
            self._state = DriverState.CLOSED
            self._rx_backoff.set()
            if self._network is not None and self._network.notifier is not None:
                self._network.notifier.stop(NOTIFIER_CYCLE_S * 40)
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

    def _send_once(self, current_ma: IntArray, control: int) -> None:
        """Command this cycle unless a fault detected in collect already sent 0 mA."""
        if self._commands_cycle != self._cycle:
            self._send_all(current_ma, control, applied=False)

    def _send_all(
        self,
        current_ma: IntArray,
        control: int,
        *,
        clamped: BoolArray | None = None,
        applied: bool = True,
    ) -> CommandReport:
        self._commands_cycle = self._cycle
        report = CommandReport(
            cycle=self._cycle,
            current_ma=current_ma,
            control=control,
            clamped=self._no_clamp if clamped is None else clamped,
            applied=applied,
        )
        self._last_report = report
        for i in range(self._n):
            self._send_command(i, int(current_ma[i]), control)
        return report

    def _encode_command(self, i: int, current_ma: int, control: int) -> can.Message:
        data = encode_command(self.node_ids[i], current_ma, control, self._tx_alive[i])
        return can.Message(arbitration_id=self._cob_ids_command[i], data=data, is_extended_id=False)

    def _send_command(self, i: int, current_ma: int, control: int) -> None:
        # The alive counter advances only once the frame is out: a failed send must
        # not make the drive see a skipped counter on the stop command that follows.
        self._send_msg(self._encode_command(i, current_ma, control))
        self._tx_alive[i] = (self._tx_alive[i] + 1) & 0xF

    def _send(self, cob_id: int, data: bytes) -> None:
        self._send_msg(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _send_msg(self, msg: can.Message) -> None:
        if self._bus is None:
            raise StateError("send", self._state.name, "connect() first")
        try:
            self._bus.send(msg)
        except can.CanError as exc:
            err = self._bus_error("send", exc, msg.arbitration_id)
            self._on_bus_error(err)
            raise err from exc

    def _bus_error(self, operation: str, exc: BaseException, frame_id: int | None) -> BusError:
        with self._lock:
            self._health.bus.bus_errors += 1
        return BusError(
            self._iface,
            self._channel,
            operation,
            f"{type(exc).__name__}: {exc}",
            frame_id=frame_id,
        )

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
        self._commands_cycle = self._cycle
        self._last_report = CommandReport(
            self._cycle, self._zero_ma, 0, self._no_clamp, applied=False
        )
        for i in range(self._n):
            try:
                self._bus.send(self._encode_command(i, 0, 0))
            except can.CanError:
                with self._lock:
                    self._health.bus.bus_errors += 1
            else:
                self._tx_alive[i] = (self._tx_alive[i] + 1) & 0xF

    def _latch(self, new: Sequence[DriverError]) -> None:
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
            self._send_all(self._zero_ma, 0, applied=False)

    def _require(
        self, allowed: set[DriverState] | frozenset[DriverState], op: str, hint: str = ""
    ) -> None:
        if self._state not in allowed:
            raise StateError(op, self._state.name, hint)

    # ------------------------------------------------------------------ internals: receiving

    def _on_frame(self, msg: can.Message) -> None:
        """Notifier thread: classify and dispatch one frame; never raises on bad input."""
        if msg.is_error_frame:
            with self._lock:
                self._health.bus.error_frames += 1
            return
        entry = None
        if not (msg.is_extended_id or msg.is_remote_frame):
            entry = self._lookup.get(msg.arbitration_id)
        if entry is None:
            with self._lock:
                self._health.bus.unknown_id += 1
            return
        kind, i = entry
        if kind == _KIND_FAST:
            self._rx_fast(i, msg.arbitration_id, msg.data)
        elif kind == _KIND_SLOW:
            self._rx_slow(i, msg.arbitration_id, msg.data)
        elif kind == _KIND_HEARTBEAT:
            self._rx_heartbeat(i, msg.data)
        elif kind == _KIND_EMCY:
            self._rx_emcy(i, msg.data)
        # _KIND_SDO: canopen's SDO client (next listener) takes it.

    def _decode_or_reject(
        self, decode: Callable[[int, bytearray], _F], dlc: int, i: int, cob_id: int, data: bytearray
    ) -> _F | None:
        """``decode(node_id, data)``, or ``None`` with the rejection counted by reason."""
        if len(data) != dlc:
            with self._lock:
                self._health.drives[i].reject(RejectReason.WRONG_LENGTH)
            return None
        try:
            return decode(self.node_ids[i], data)
        except ProtocolError:
            with self._lock:
                self._health.drives[i].reject(_crc_or_malformed(cob_id, data))
            return None

    def _rx_fast(self, i: int, cob_id: int, data: bytearray) -> None:
        fb = self._decode_or_reject(decode_feedback_fast, DLC_FEEDBACK_FAST, i, cob_id, data)
        if fb is None:
            return
        h = self._health.drives[i]
        now = self._clock.now_s()
        with self._lock:
            if not self._accept(self._fast_check[i].check(fb.alive), i, h):
                return
            self._lost_budget[i] = 0
            self._pos[i] = fb.position_counts
            self._vel[i] = fb.velocity_mrad_s
            self._bridge[i] = fb.bridge_counts
            self._status[i] = fb.status
            self._fast_rx_s[i] = now
            h.accepted_fast += 1
            h.last_valid_rx_s = now
            if self._collected:
                self._health.bus.late_frames += 1
            elif self._fast_cycle[i] != self._cycle:
                self._fast_cycle[i] = self._cycle
                self._pending_fast -= 1
                if self._pending_fast <= 0 and self._pending_slow <= 0:
                    self._cond.notify_all()

    def _accept(self, verdict: Any, i: int, h: Any) -> bool:
        if verdict.accepted:
            return True
        if verdict.reason == "skipped" and 0 < verdict.missing <= self._lost_budget[i]:
            h.accepted_after_loss += 1
            return True
        h.reject(_counter_reason(verdict))
        return False

    def _rx_slow(self, i: int, cob_id: int, data: bytearray) -> None:
        fb = self._decode_or_reject(decode_feedback_slow, DLC_FEEDBACK_SLOW, i, cob_id, data)
        if fb is None:
            return
        h = self._health.drives[i]
        now = self._clock.now_s()
        with self._lock:
            verdict = self._slow_check[i].check(fb.alive)
            if not verdict.accepted:
                h.reject(_counter_reason(verdict))
                return
            self._slow_current[i] = fb.current_ma
            self._statusword[i] = fb.statusword
            h.accepted_slow += 1
            h.last_valid_rx_s = now
            if self._collected:
                return
            cycle = self._cycle
            was_due = self._slow_due[i] == cycle
            if self._slow_cycle[i] != cycle:
                self._slow_cycle[i] = cycle
                if was_due:
                    self._pending_slow -= 1
            self._slow_due[i] = cycle + self._tpdo2_n
            if self._pending_fast <= 0 and self._pending_slow <= 0:
                self._cond.notify_all()

    def _rx_heartbeat(self, i: int, data: bytearray) -> None:
        node_id = self.node_ids[i]
        h = self._health.drives[i]
        if len(data) != DLC_HEARTBEAT:
            with self._lock:
                h.reject(RejectReason.WRONG_LENGTH)
            return
        try:
            state = decode_heartbeat(node_id, data).state
        except ProtocolError:
            with self._lock:
                h.reject(RejectReason.MALFORMED)
            return
        now = self._clock.now_s()
        with self._lock:
            h.heartbeats += 1
            h.last_heartbeat_s = now
            h.last_valid_rx_s = now
            h.heartbeat_state = state
            if state == NmtState.BOOT_UP:
                self._bootup[i] = True
                self._cond.notify_all()
            if not self._nmt_started:
                return
            if state == NmtState.OPERATIONAL:
                self._hb_operational[i] = True
            elif state == NmtState.BOOT_UP or self._hb_operational[i]:
                self._events.append(
                    DriveFault(
                        node_id,
                        FaultReason.NMT_STATE,
                        f"heartbeat reports NMT state {NmtState(state).name}",
                        t_s=now,
                    )
                )

    def _rx_emcy(self, i: int, data: bytearray) -> None:
        node_id = self.node_ids[i]
        h = self._health.drives[i]
        if len(data) != DLC_EMCY:
            with self._lock:
                h.reject(RejectReason.WRONG_LENGTH)
            return
        emcy = decode_emcy(node_id, data)
        now = self._clock.now_s()
        with self._lock:
            h.emergencies += 1
            h.last_emcy_code = emcy.error_code
            h.last_valid_rx_s = now
            if emcy.error_code != 0:
                self._events.append(
                    DriveFault(
                        node_id,
                        FaultReason.EMERGENCY,
                        f"EMCY {emcy_name(emcy.error_code)}, error register"
                        f" 0x{emcy.error_register:02X}",
                        error_code=emcy.error_code,
                        t_s=now,
                    )
                )

    def _on_rx_error(self, exc: Exception) -> None:
        """Notifier thread: a receive failed (or a bug in the dispatch): record it for collect."""
        if isinstance(exc, (can.CanError, OSError)):
            err: DriverError = BusError(
                self._iface, self._channel, "receive", f"{type(exc).__name__}: {exc}"
            )
        else:
            err = DriverError(f"receive path failed: {type(exc).__name__}: {exc}")
        with self._cond:
            self._health.bus.bus_errors += 1
            if self._rx_failure is None:
                self._rx_failure = err
            self._cond.notify_all()
        if self._network is not None and self._network.notifier is not None:
            # Handled here: do not let canopen's Network.check() re-raise it on every send.
            self._network.notifier.exception = None
        self._rx_backoff.wait(_RX_ERROR_BACKOFF_S)


def _counter_reason(verdict: Any) -> RejectReason:
    """The reject reason of an alive-counter verdict that was not accepted."""
    return (
        RejectReason.REPEATED_COUNTER
        if verdict.reason == "repeated"
        else RejectReason.SKIPPED_COUNTER
    )


def _crc_or_malformed(cob_id: int, data: bytes | bytearray) -> RejectReason:
    """Why a frame of the right length failed to decode: CRC, or reserved bits."""
    if crc8_update(e2e_seed_for_cob_id(cob_id), data) != CRC8_RESIDUE:
        return RejectReason.BAD_CRC
    return RejectReason.MALFORMED


def _fault_key(fault: DriverError) -> tuple[object, ...]:
    if isinstance(fault, DriveFault):
        return ("drive", fault.node_id, fault.reason)
    if isinstance(fault, BusError):
        return ("bus", fault.operation)
    return ("other", str(fault))


__all__ = [
    "CYCLING_STATES",
    "CommandReport",
    "DriveClient",
    "DriverState",
    "FeedbackSet",
]
