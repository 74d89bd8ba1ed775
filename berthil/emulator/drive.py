"""One emulated BERT II drive on the bus side: NMT, heartbeat, enable, watchdog, status, EMCY.

Pure: stdlib and :mod:`berthil.protocol` only (no python-can, canopen, numpy). Every
method takes the drive's time ``now_s`` [s] as an argument and returns the frames the
drive sends in answer, as ``(cob_id, data)`` pairs, so a test can replay an exact
RX/TX byte script without a bus. The bus-facing runner (:mod:`berthil.emulator.node`)
owns the SDO server, the physics and the clock; it asks each drive what its power stage
applies (:meth:`EmulatedDrive.power`) and hands the sensor readings back on SYNC.

Behaviour (``drivers/README.md``, CiA 301 / CiA 402 where they apply):

* **NMT**: power-on and reset give a boot-up heartbeat (state 0x00), then
  PRE-OPERATIONAL; START -> OPERATIONAL, STOP -> STOPPED, ENTER PRE-OPERATIONAL.
  PDOs are exchanged only in OPERATIONAL; leaving it switches the power stage off.
  RESET COMMUNICATION restores the communication parameters (0x1017, 0x1801:02) and the
  alive counters; RESET NODE also restores the application parameters (0x2201, 0x2202)
  and clears every error.
* **Heartbeat** every 0x1017 ms (0: none) after boot-up, carrying the NMT state.
* **Enable** (CiA 402-like power state machine, :class:`PowerState`): power-on, NMT
  reset, leaving OPERATIONAL, quick stop, a latched fault and a fault reset all put the
  drive in SWITCH ON DISABLED. From there it takes three valid commands in order:
  *shutdown* (switch on 0, enable 0) -> READY TO SWITCH ON, *switch on* (switch on 1,
  enable 0) -> SWITCHED ON, *enable operation* (both 1) -> OPERATION ENABLED, where the
  setpoint is applied. A command that does not fit the state changes nothing, so a drive
  that was reset while its master kept sending *enable operation* stays off. *Shutdown*
  from any enabled state goes back to READY TO SWITCH ON, *switch on* from OPERATION
  ENABLED to SWITCHED ON (disable operation). A rising edge of *fault reset* clears the
  latched errors (EMCY 0x0000 follows, as CiA 301 does when the last error goes).
* **Command watchdog** (0x2201 ms): armed by the first valid RPDO1 after NMT START.
  No valid command (right DLC, good CRC, no reserved bit, alive counter accepted)
  for longer than the watchdog time: current 0, *watchdog expired*, fault latched,
  EMCY 0x8250 -- until fault reset.
* **Current limit** (0x2202 mA): the setpoint is clipped; *current limit active*
  (TPDO1 bit 50, statusword bit 11) while an enabled drive clips.
* **Heartbeat consumer** (0x1016:01): once the first heartbeat of the producer has
  arrived, a gap longer than the consumer time latches a fault with EMCY 0x8130.
* **EMCY** on entering an error: 0x8250 watchdog, 0x8130 heartbeat consumer, 0x8210
  RPDO with the wrong DLC (not latched: it clears with the next valid command), any
  injected code (latched).

Timer resolution: the watchdog and the heartbeat are checked whenever :meth:`tick`
runs (every SYNC in lock-step, every control period in real time; the node leaves it out
while :attr:`EmulatedDrive.timers_due_s`, a lower bound of every deadline, lies ahead),
so a watchdog trips at most one period after its deadline.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum

from berthil.errors import ProtocolError
from berthil.protocol.codec import (
    EMCY_ERROR_REGISTER,
    NEXT_ALIVE,
    AliveCounterCheck,
    ControlBit,
    EmcyCode,
    ErrorRegister,
    NmtCommand,
    NmtState,
    RejectReason,
    StatusBit,
    Statusword,
    decode_command_values,
    encode_emcy,
    encode_feedback_fast_values,
    encode_feedback_slow,
    encode_heartbeat,
)
from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_RPDO1_BASE,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
    NODE_ID_MAX,
    NODE_ID_MIN,
    check_node_id,
)

Frame = tuple[int, bytes]
"""A frame a drive sends: (COB-ID, data bytes)."""

# Plain ints of the flag values: IntFlag arithmetic costs ~1 µs per operation.
_ENABLE = int(ControlBit.ENABLE_OPERATION)
_QUICK_STOP = int(ControlBit.QUICK_STOP)
_FAULT_RESET = int(ControlBit.FAULT_RESET)
_SWITCH_ON = int(ControlBit.SWITCH_ON)
_ST_ENABLED = int(StatusBit.OPERATION_ENABLED)
_ST_FAULT = int(StatusBit.FAULT)
_ST_LIMIT = int(StatusBit.CURRENT_LIMIT_ACTIVE)
_ST_WATCHDOG = int(StatusBit.WATCHDOG_EXPIRED)
_ST_ENABLED_LIMIT = _ST_ENABLED | _ST_LIMIT
_SW_READY = int(Statusword.READY_TO_SWITCH_ON)
_SW_SWITCHED_ON = int(Statusword.READY_TO_SWITCH_ON | Statusword.SWITCHED_ON)
_SW_ENABLED = int(Statusword.SWITCHED_ON | Statusword.OPERATION_ENABLED)
_SW_DISABLED = int(Statusword.SWITCH_ON_DISABLED)
_SW_FAULT = int(Statusword.FAULT)
_SW_WARNING = int(Statusword.WARNING)
_SW_LIMIT = int(Statusword.INTERNAL_LIMIT_ACTIVE)
_SW_WATCHDOG = int(Statusword.WATCHDOG_EXPIRED)
_OPERATIONAL = NmtState.OPERATIONAL
_PDO_LENGTH_ERROR = int(EmcyCode.PDO_LENGTH_ERROR)

TIME_EPS_S = 1e-9
"""Tolerance of the drive's time comparisons [s]: simulated times are sums of periods."""
_TIMER_MARGIN_S = 1e-6
"""How far :attr:`EmulatedDrive.timers_due_s` lies before the earliest timer deadline [s]:
far more than the rounding of the deadline comparisons (and than ``TIME_EPS_S``)."""
TPDO2_TRANSMISSION_TYPE_MIN = 1
"""Smallest TPDO2 transmission type accepted: synchronous, every SYNC."""
TPDO2_TRANSMISSION_TYPE_MAX = 240
"""Largest synchronous transmission type (CiA 301: every 240th SYNC)."""

_START_STATES = (NmtState.PRE_OPERATIONAL, NmtState.STOPPED, NmtState.OPERATIONAL)


class PowerState(IntEnum):
    """The drive's power state (CiA 402 names; FAULT is the latched-fault flag)."""

    SWITCH_ON_DISABLED = 0
    READY_TO_SWITCH_ON = 1
    SWITCHED_ON = 2
    OPERATION_ENABLED = 3


_SOD = PowerState.SWITCH_ON_DISABLED
_READY = PowerState.READY_TO_SWITCH_ON
_SWITCHED_ON = PowerState.SWITCHED_ON
_OPERATION_ENABLED = PowerState.OPERATION_ENABLED


def _power_after(power: PowerState, control: int) -> PowerState:
    """Where a valid command with ``control`` bits takes a drive in ``power`` when no fault
    is latched and no fault reset begins (CiA 402; see the module docstring)."""
    if control & _QUICK_STOP:
        return _SOD
    if not control & _SWITCH_ON:  # shutdown
        return _READY
    if not control & _ENABLE:  # switch on (or disable operation)
        return power if power is _SOD else _SWITCHED_ON
    if power is _SWITCHED_ON:  # enable operation
        return _OPERATION_ENABLED
    return power  # a command that does not fit the state changes nothing


_POWER_AFTER: tuple[tuple[PowerState, ...], ...] = tuple(
    tuple(_power_after(power, control) for control in range(16)) for power in PowerState
)
""":func:`_power_after` as a table ``[power][control]``: one lookup per command."""


@dataclass(slots=True)
class DriveSdoParams:
    """The parameters a master can write over SDO; defaults come from the EDS.

    (The drive's physical model, torque constant, gear, encoder and bridge, is
    :class:`berthil.drives.JointDriveParams`.)

    Attributes:
        heartbeat_producer_time_ms: object 0x1017 [ms], 0 = no heartbeat.
        tpdo2_transmission_type: object 0x1801:02, a TPDO2 every N-th SYNC [1..240].
        command_watchdog_time_ms: object 0x2201 [ms].
        current_limit_ma: object 0x2202 [mA].
        consumer_heartbeat: object 0x1016:01 as a raw UINT32: bits 16-23 the producer's
            node id, bits 0-15 the consumer time [ms]; 0 = no heartbeat consumed.
    """

    heartbeat_producer_time_ms: int
    tpdo2_transmission_type: int
    command_watchdog_time_ms: int
    current_limit_ma: int
    consumer_heartbeat: int = 0

    @property
    def consumed_node_id(self) -> int:
        """Node id whose heartbeat this drive consumes (0: none)."""
        return (self.consumer_heartbeat >> 16) & 0xFF if self.consumer_time_ms else 0

    @property
    def consumer_time_ms(self) -> int:
        """Heartbeat consumer time [ms] (0: not monitored)."""
        return self.consumer_heartbeat & 0xFFFF

    def copy(self) -> DriveSdoParams:
        return replace(self)


@dataclass(slots=True)
class DriveStats:
    """Counters of one drive (what it received and sent)."""

    commands_valid: int = 0
    commands_rejected: dict[RejectReason, int] = field(
        default_factory=lambda: dict.fromkeys(RejectReason, 0)
    )
    """Refused RPDO1 frames per reason (the protocol's :class:`RejectReason`)."""
    syncs: int = 0
    """SYNCs answered in OPERATIONAL."""
    heartbeats_sent: int = 0
    emcy_sent: int = 0
    watchdog_trips: int = 0
    fault_resets: int = 0


class EmulatedDrive:
    """The bus behaviour of one drive (see the module docstring).

    Args:
        node_id: CANopen node id [1..127].
        defaults: parameter values after power-on and reset (the EDS defaults).
        command_max_lost_frames: an RPDO1 whose alive counter skips at most this many
            frames is still valid (AUTOSAR E2E MaxDeltaCounter - 1); 0: strictly +1.
        auto_operational: enter OPERATIONAL by itself after boot-up (self-starting).

    Not thread-safe: the runner serialises every call.
    """

    # Slots: a drive has more attributes than CPython's instance-dict fast path takes (30),
    # and its per-frame methods read and write them all the time.
    __slots__ = (
        "_alive_fast",
        "_alive_slow",
        "_applied_setpoint_ma",
        "_bridge_warning",
        "_command_check",
        "_consumed_s",
        "_consumer_armed",
        "_errors",
        "_fault",
        "_last_valid_s",
        "_limit_active",
        "_next_heartbeat_s",
        "_power",
        "_prev_fault_reset",
        "_setpoint_ma",
        "_sync_count",
        "_watchdog_armed",
        "_watchdog_expired",
        "auto_operational",
        "cob_id_emcy",
        "cob_id_heartbeat",
        "cob_id_rpdo1",
        "cob_id_tpdo1",
        "cob_id_tpdo2",
        "command_max_lost_frames",
        "defaults",
        "heartbeat_muted",
        "nmt_state",
        "node_id",
        "params",
        "stats",
        "timers_due_s",
    )

    def __init__(
        self,
        node_id: int,
        defaults: DriveSdoParams,
        *,
        command_max_lost_frames: int = 1,
        auto_operational: bool = False,
    ) -> None:
        self.node_id = check_node_id(node_id)
        self.defaults = defaults.copy()
        self.params = defaults.copy()
        self.command_max_lost_frames = command_max_lost_frames
        self.auto_operational = auto_operational
        self.stats = DriveStats()
        self.cob_id_tpdo1 = COB_ID_TPDO1_BASE + node_id
        self.cob_id_tpdo2 = COB_ID_TPDO2_BASE + node_id
        self.cob_id_rpdo1 = COB_ID_RPDO1_BASE + node_id
        self.cob_id_emcy = COB_ID_EMCY_BASE + node_id
        self.cob_id_heartbeat = COB_ID_HEARTBEAT_BASE + node_id
        self.heartbeat_muted = False
        """Fault injection: produce no heartbeat while True."""
        self.nmt_state = NmtState.BOOT_UP
        self._errors: dict[int, bool] = {}  # active EMCY code -> latches a fault
        self._fault = False
        self._watchdog_expired = False
        self._power = _SOD
        self._setpoint_ma = 0
        self._applied_setpoint_ma = 0
        self._limit_active = False
        self._prev_fault_reset = False
        self._watchdog_armed = False
        self._last_valid_s = 0.0
        self._next_heartbeat_s = 0.0
        self._sync_count = 0
        self._command_check = AliveCounterCheck()
        # the alive counters of TPDO1 and TPDO2 (0, 1, ..., 15, 0, ...), plain ints: one
        # attribute each instead of an AliveCounter object and a method call per frame
        self._alive_fast = 0
        self._alive_slow = 0
        self._bridge_warning = False
        self._consumer_armed = False
        self._consumed_s = 0.0
        self.timers_due_s = -math.inf
        """Before this time [s] :meth:`tick` has nothing to do (no timer can fire), so the
        node skips it: a lower bound of the watchdog, heartbeat-consumer and heartbeat
        deadlines, recomputed by every tick and by everything that can bring a deadline
        forward (arming, SDO writes, boot, a heartbeat consumed)."""

    # ------------------------------------------------------------------ state

    @property
    def operational(self) -> bool:
        return self.nmt_state is NmtState.OPERATIONAL

    @property
    def operation_enabled(self) -> bool:
        """Power stage on: the (clipped) setpoint is applied."""
        return self.nmt_state is _OPERATIONAL and self._power is _OPERATION_ENABLED

    @property
    def power_state(self) -> PowerState:
        """Where the drive is in its power state machine (see the module docstring)."""
        return self._power

    @property
    def fault(self) -> bool:
        """A latched fault (cleared by a fault-reset edge or NMT reset node)."""
        return self._fault

    @property
    def watchdog_expired(self) -> bool:
        return self._watchdog_expired

    @property
    def current_limit_active(self) -> bool:
        return self._limit_active and self.operation_enabled

    @property
    def setpoint_ma(self) -> int:
        """Last valid setpoint as commanded (before the current limit) [mA]."""
        return self._setpoint_ma

    @property
    def errors(self) -> tuple[int, ...]:
        """Active EMCY error codes, oldest first."""
        return tuple(self._errors)

    @property
    def error_register(self) -> int:
        """CiA 301 error register (object 0x1001): OR of the active errors' registers."""
        register = 0
        for code in self._errors:
            register |= _register_of(code)
        return register

    @property
    def status(self) -> int:
        """TPDO1 status bits (:class:`~berthil.protocol.codec.StatusBit`)."""
        status = 0
        if self._power is _OPERATION_ENABLED and self.nmt_state is _OPERATIONAL:
            status = _ST_ENABLED_LIMIT if self._limit_active else _ST_ENABLED
        if self._fault:
            status |= _ST_FAULT
        if self._watchdog_expired:
            status |= _ST_WATCHDOG
        return status

    @property
    def statusword(self) -> int:
        """CiA 402 statusword (object 0x6041, TPDO2)."""
        power = self._power
        if self._fault:
            word = _SW_FAULT
        elif power is _SOD:
            word = _SW_DISABLED
        elif power is _READY:
            word = _SW_READY
        elif power is _SWITCHED_ON:
            word = _SW_SWITCHED_ON
        else:
            word = _SW_READY | _SW_ENABLED
            if self._limit_active:
                word |= _SW_LIMIT
        if self._bridge_warning or any(not latch for latch in self._errors.values()):
            word |= _SW_WARNING
        if self._watchdog_expired:
            word |= _SW_WATCHDOG
        return word

    def power(self) -> tuple[int, bool]:
        """What the power stage applies this period: (setpoint after the limit [mA], on)
        (:func:`powers_into` for this drive alone)."""
        current_ma, enabled = [0], [False]
        powers_into((self,), current_ma, enabled)
        return current_ma[0], enabled[0]

    # ------------------------------------------------------------------ NMT

    def power_on(self, now_s: float) -> list[Frame]:
        """Switch on: like NMT reset node (boot-up heartbeat, then PRE-OPERATIONAL)."""
        return self._boot(now_s, application=True)

    def on_nmt(self, command: int, now_s: float) -> list[Frame]:
        """Apply an NMT command addressed to this drive (or broadcast)."""
        if command == NmtCommand.RESET_NODE:
            return self._boot(now_s, application=True)
        if command == NmtCommand.RESET_COMMUNICATION:
            return self._boot(now_s, application=False)
        if self.nmt_state not in _START_STATES:
            return []
        if command == NmtCommand.START:
            self._enter_operational(now_s)
        elif command == NmtCommand.STOP:
            self._leave_operational(NmtState.STOPPED)
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self._leave_operational(NmtState.PRE_OPERATIONAL)
        return []

    def _boot(self, now_s: float, *, application: bool) -> list[Frame]:
        self._leave_operational(NmtState.BOOT_UP)
        self.params.heartbeat_producer_time_ms = self.defaults.heartbeat_producer_time_ms
        self.params.tpdo2_transmission_type = self.defaults.tpdo2_transmission_type
        self.params.consumer_heartbeat = self.defaults.consumer_heartbeat
        self._consumer_armed = False
        if application:
            self.params.command_watchdog_time_ms = self.defaults.command_watchdog_time_ms
            self.params.current_limit_ma = self.defaults.current_limit_ma
            self._errors.clear()
            self._fault = False
            self._watchdog_expired = False
        self._alive_fast = 0
        self._alive_slow = 0
        self._prev_fault_reset = False
        out: list[Frame] = [(self.cob_id_heartbeat, encode_heartbeat(self.node_id, 0))]
        self.stats.heartbeats_sent += 1
        self.nmt_state = NmtState.PRE_OPERATIONAL
        self._next_heartbeat_s = now_s + self.params.heartbeat_producer_time_ms * 1e-3
        if self.auto_operational:
            self._enter_operational(now_s)
        self._reschedule()
        return out

    def _enter_operational(self, now_s: float) -> None:
        if self.nmt_state is not NmtState.OPERATIONAL:
            self._sync_count = 0
            self._command_check.reset()
            self._watchdog_armed = False
        self.nmt_state = NmtState.OPERATIONAL
        self._last_valid_s = now_s

    def _leave_operational(self, state: NmtState) -> None:
        self.nmt_state = state
        self._power = _SOD
        self._setpoint_ma = 0
        self._applied_setpoint_ma = 0
        self._limit_active = False
        self._watchdog_armed = False

    # ------------------------------------------------------------------ commands

    def on_command(self, data: bytes | bytearray, now_s: float) -> list[Frame]:
        """Handle an RPDO1 (raw data bytes as received)."""
        if self.nmt_state is not _OPERATIONAL:
            self.stats.commands_rejected[RejectReason.NOT_OPERATIONAL] += 1
            return []
        try:
            setpoint, control, alive = decode_command_values(self.cob_id_rpdo1, self.node_id, data)
        except ProtocolError as exc:
            reason = exc.reason or RejectReason.MALFORMED
            self.stats.commands_rejected[reason] += 1
            if reason is RejectReason.WRONG_LENGTH:
                return self._raise_error(EmcyCode.PDO_LENGTH_ERROR, latch=False)
            return []
        reject = self._command_check.accept(alive, self.command_max_lost_frames)
        if reject is not None:
            self.stats.commands_rejected[reject] += 1
            return []
        self.stats.commands_valid += 1
        self._last_valid_s = now_s  # the watchdog's deadline moves on (timers_due_s stays below)
        if not self._watchdog_armed:  # the first valid command arms it: a new deadline
            self._watchdog_armed = True
            self._reschedule()
        if self._errors or control & _FAULT_RESET or self._prev_fault_reset or self._fault:
            out, power = self._command_events(control)
        else:  # no error, no fault, no fault reset: the power state machine alone
            out = []
            power = _POWER_AFTER[self._power][control]  # _power_after, looked up
        self._power = power
        self._setpoint_ma = setpoint
        # operation enabled (OPERATIONAL is given here): the limited setpoint applies
        if power is _OPERATION_ENABLED:
            limit = self.params.current_limit_ma
            if setpoint > limit:
                self._applied_setpoint_ma, self._limit_active = limit, True
            elif setpoint < -limit:
                self._applied_setpoint_ma, self._limit_active = -limit, True
            else:
                self._applied_setpoint_ma, self._limit_active = setpoint, False
        else:
            self._applied_setpoint_ma, self._limit_active = 0, False
        return out

    def _command_events(self, control: int) -> tuple[list[Frame], PowerState]:
        """A valid command while an error is active, a fault is latched or the fault-reset
        bit is (or was) set: the EMCYs it causes and the power state it leads to."""
        out: list[Frame] = []
        if self._errors and _PDO_LENGTH_ERROR in self._errors:
            out = self._clear_errors((EmcyCode.PDO_LENGTH_ERROR,))
        fault_reset = (control & _FAULT_RESET) != 0
        reset_edge = fault_reset and not self._prev_fault_reset
        self._prev_fault_reset = fault_reset
        if reset_edge:
            self.stats.fault_resets += 1
            self._watchdog_expired = False  # the watchdog runs again
            self._reschedule()
            self._fault = False
            out += self._clear_errors(tuple(self._errors))
            return out, _SOD  # CiA 402: fault reset -> switch on disabled
        if self._fault:
            return out, _SOD  # a latched fault ignores every command but the reset
        return out, _POWER_AFTER[self._power][control]

    # ------------------------------------------------------------------ time

    def tick(self, now_s: float) -> list[Frame]:
        """Run the timers at ``now_s``: command watchdog, heartbeat producer."""
        out: list[Frame] = []
        params = self.params
        if (
            self._watchdog_armed
            and not self._watchdog_expired
            and self.nmt_state is _OPERATIONAL
            and now_s - self._last_valid_s > params.command_watchdog_time_ms * 1e-3 + TIME_EPS_S
        ):
            out = self._trip_watchdog()
        if (
            self._consumer_armed
            and now_s - self._consumed_s > params.consumer_time_ms * 1e-3 + TIME_EPS_S
        ):
            self._consumer_armed = False  # re-armed by the producer's next heartbeat
            out += self._raise_error(EmcyCode.HEARTBEAT_ERROR, latch=True)
        if now_s >= self._next_heartbeat_s - TIME_EPS_S:
            period_ms = params.heartbeat_producer_time_ms
            if period_ms > 0 and not self.heartbeat_muted:
                period_s = period_ms * 1e-3
                self._next_heartbeat_s += period_s
                if self._next_heartbeat_s <= now_s + TIME_EPS_S:  # fell behind (or unmuted)
                    self._next_heartbeat_s = now_s + period_s
                out.append((self.cob_id_heartbeat, encode_heartbeat(self.node_id, self.nmt_state)))
                self.stats.heartbeats_sent += 1
        self._reschedule()
        return out

    def _reschedule(self) -> None:
        """:attr:`timers_due_s` from the deadlines of :meth:`tick` as they stand now.

        The heartbeat producer counts whether muted or not (muted, its deadline stays
        in the past until unmuted, so tick() runs every time, as it must to notice).
        """
        due = self._next_heartbeat_s
        if self._watchdog_armed and not self._watchdog_expired and self.nmt_state is _OPERATIONAL:
            due = min(due, self._last_valid_s + self.params.command_watchdog_time_ms * 1e-3)
        if self._consumer_armed:
            due = min(due, self._consumed_s + self.params.consumer_time_ms * 1e-3)
        self.timers_due_s = due - _TIMER_MARGIN_S

    def on_heartbeat(self, producer_node_id: int, now_s: float) -> None:
        """A heartbeat of ``producer_node_id`` arrived (consumer heartbeat, 0x1016)."""
        if producer_node_id == self.params.consumed_node_id and self.params.consumer_time_ms:
            self._consumer_armed = True
            self._consumed_s = now_s
            self._reschedule()

    def _trip_watchdog(self) -> list[Frame]:
        self.stats.watchdog_trips += 1
        self._watchdog_expired = True
        self._power = _SOD
        self._setpoint_ma = 0
        self._applied_setpoint_ma = 0
        self._limit_active = False
        return self._raise_error(EmcyCode.RPDO_TIMEOUT, latch=True)

    # ------------------------------------------------------------------ SYNC

    def on_sync(
        self,
        position_counts: int,
        velocity_mrad_s: int,
        bridge_counts: int,
        applied_current_ma: int,
        bridge_saturated: bool,
    ) -> list[Frame]:
        """Answer a SYNC with the sampled readings: TPDO1, and TPDO2 every N-th SYNC.

        Nothing is sent outside OPERATIONAL. Readings are saturated to their fields.
        (:func:`answer_sync_into` for this drive alone.)
        """
        out: list[Frame] = []
        readings = (
            (position_counts,),
            (velocity_mrad_s,),
            (bridge_counts,),
            (applied_current_ma,),
            (bridge_saturated,),
        )
        answer_sync_into((self,), readings, lambda cob_id, data: out.append((cob_id, data)))
        return out

    def _tpdo2(self, applied_current_ma: int, enabled: bool) -> Frame:
        """The TPDO2 of the SYNC being answered (its alive counter moves on)."""
        alive = self._alive_slow
        self._alive_slow = NEXT_ALIVE[alive]
        slow = encode_feedback_slow(
            self.node_id,
            applied_current_ma if enabled else 0,
            self.statusword,
            alive,
            saturate=True,
        )
        return self.cob_id_tpdo2, slow

    # ------------------------------------------------------------------ errors

    def inject_fault(self, error_code: int) -> list[Frame]:
        """Latch a drive fault with EMCY ``error_code`` (fault injection); power stage off."""
        if not 0x0001 <= error_code <= 0xFFFF:
            raise ProtocolError(
                f"EMCY error code must be 0x0001..0xFFFF, got {error_code!r}",
                frame_id=self.cob_id_emcy,
                node_id=self.node_id,
            )
        return self._raise_error(error_code, latch=True)

    def _raise_error(self, code: int, *, latch: bool) -> list[Frame]:
        if latch:
            self._fault = True
            self._power = _SOD
            self._applied_setpoint_ma = 0
            self._limit_active = False
        if code in self._errors:
            self._errors[code] = self._errors[code] or latch
            return []
        self._errors[code] = latch
        return [self._emcy(code)]

    def _clear_errors(self, codes: tuple[int, ...]) -> list[Frame]:
        had = bool(self._errors)
        for code in codes:
            self._errors.pop(code, None)
        if had and not self._errors:
            return [self._emcy(EmcyCode.NO_ERROR)]
        return []

    def _emcy(self, code: int) -> Frame:
        self.stats.emcy_sent += 1
        register = self.error_register  # includes ``code``: it is active by now
        return self.cob_id_emcy, encode_emcy(self.node_id, code, register)

    # ------------------------------------------------------------------ parameters (SDO)

    def set_heartbeat_producer_time_ms(self, value_ms: int, now_s: float) -> None:
        """Object 0x1017 written: the next heartbeat is due one new period from now."""
        self.params.heartbeat_producer_time_ms = value_ms
        self._next_heartbeat_s = now_s + value_ms * 1e-3
        self._reschedule()

    def set_tpdo2_transmission_type(self, value: int) -> None:
        """Object 0x1801:02 written [1..240]."""
        if not TPDO2_TRANSMISSION_TYPE_MIN <= value <= TPDO2_TRANSMISSION_TYPE_MAX:
            raise ProtocolError(
                f"TPDO2 transmission type must be {TPDO2_TRANSMISSION_TYPE_MIN}.."
                f"{TPDO2_TRANSMISSION_TYPE_MAX}, got {value}",
                node_id=self.node_id,
            )
        self.params.tpdo2_transmission_type = value

    def set_command_watchdog_time_ms(self, value_ms: int, now_s: float) -> None:
        """Object 0x2201 written; the running watchdog period restarts now."""
        self.params.command_watchdog_time_ms = value_ms
        if self._watchdog_armed:
            self._last_valid_s = max(self._last_valid_s, now_s)
        self._reschedule()

    def set_current_limit_ma(self, value_ma: int) -> None:
        """Object 0x2202 written; the setpoint being applied is clipped to it at once."""
        self.params.current_limit_ma = value_ma
        if self.operation_enabled:
            setpoint = self._setpoint_ma
            self._applied_setpoint_ma = max(-value_ma, min(value_ma, setpoint))
            self._limit_active = setpoint > value_ma or setpoint < -value_ma

    def set_consumer_heartbeat(self, raw: int) -> None:
        """Object 0x1016:01 written (bits 16-23 producer node id, bits 0-15 time [ms])."""
        producer = (raw >> 16) & 0xFF
        if raw >> 24 or (raw & 0xFFFF and not NODE_ID_MIN <= producer <= NODE_ID_MAX):
            raise ProtocolError(
                f"consumer heartbeat 0x{raw:08X}: bits 16-23 must be a node id 1..127,"
                " bits 24-31 zero",
                node_id=self.node_id,
            )
        self.params.consumer_heartbeat = raw
        self._consumer_armed = False


def powers_into(
    drives: Sequence[EmulatedDrive], current_ma: list[int], enabled: list[bool]
) -> None:
    """What the power stage of every drive applies this period, into ``current_ma[i]``
    (the setpoint after the limit [mA]) and ``enabled[i]`` (on): the applied setpoint while
    OPERATION ENABLED in OPERATIONAL, else 0 and off. One call per period for all drives
    (:meth:`EmulatedDrive.power` asks it for one)."""
    for i, drive in enumerate(drives):
        if drive._power is _OPERATION_ENABLED and drive.nmt_state is _OPERATIONAL:
            current_ma[i] = drive._applied_setpoint_ma
            enabled[i] = True
        else:
            current_ma[i] = 0
            enabled[i] = False


def answer_sync_into(
    drives: Sequence[EmulatedDrive],
    readings: tuple[Sequence[int], Sequence[int], Sequence[int], Sequence[int], Sequence[bool]],
    send: Callable[[int, bytes], None],
) -> int:
    """:meth:`EmulatedDrive.on_sync` of every drive, each frame handed to ``send`` as it is
    made: every OPERATIONAL drive's TPDO1 in drive order, then the TPDO2s due (the bus
    order of a real SYNC). One call per SYNC for all drives; returns the frames sent.

    ``readings``: ``(position_counts, velocity_mrad_s, bridge_counts, applied_current_ma,
    bridge_saturated)``, each one value per drive (:attr:`SensorReadings.lists
    <berthil.emulator.sensors.SensorReadings.lists>`). Readings are saturated to their fields.
    """
    positions, velocities, bridges, currents, saturations = readings
    slow: list[Frame] | None = None
    sent = 0
    # By index, not a zip of six: a zip's set-up costs more than the lookups (each reading
    # list has one entry per drive, SensorReadings.lists; a short one raises IndexError).
    for i, drive in enumerate(drives):
        if drive.nmt_state is not _OPERATIONAL:
            continue  # PDOs are exchanged only in OPERATIONAL
        drive._bridge_warning = saturations[i]
        drive.stats.syncs += 1
        count = drive._sync_count = drive._sync_count + 1
        alive = drive._alive_fast
        drive._alive_fast = NEXT_ALIVE[alive]
        # :attr:`EmulatedDrive.status` inlined; OPERATIONAL is given here
        enabled = drive._power is _OPERATION_ENABLED
        status = (_ST_ENABLED_LIMIT if drive._limit_active else _ST_ENABLED) if enabled else 0
        if drive._fault:
            status |= _ST_FAULT
        if drive._watchdog_expired:
            status |= _ST_WATCHDOG
        cob_id = drive.cob_id_tpdo1
        send(
            cob_id,
            encode_feedback_fast_values(
                cob_id,
                drive.node_id,
                positions[i],
                velocities[i],
                bridges[i],
                status,
                alive,
                True,  # saturate the readings to their fields, as the drive does
            ),
        )
        sent += 1
        if not count % drive.params.tpdo2_transmission_type:
            if slow is None:
                slow = []
            slow.append(drive._tpdo2(currents[i], enabled))
    if slow is not None:
        for cob_id, data in slow:
            send(cob_id, data)
        sent += len(slow)
    return sent


def _register_of(code: int) -> int:
    register = EMCY_ERROR_REGISTER.get(code)  # type: ignore[call-overload]
    if register is None:
        return int(ErrorRegister.GENERIC)
    return int(register)


__all__ = [
    "TIME_EPS_S",
    "DriveSdoParams",
    "DriveStats",
    "EmulatedDrive",
    "Frame",
    "PowerState",
    "answer_sync_into",
    "powers_into",
]
