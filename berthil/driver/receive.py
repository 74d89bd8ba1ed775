"""The master's receive path: one reader of the bus, in the caller's thread.

:class:`Receiver` reads the bus itself whenever the drive client has to wait for
frames (a cycle's feedback, a boot-up, an SDO response) and before every SYNC: it takes
everything queued at once (:func:`~berthil.bus.frame_drain`, light frames; on the
virtual bus no :class:`can.Message` is built) and, in a real-time wait, blocks for the
next frame (:func:`~berthil.bus.frame_reader`). There is no background thread: every
frame is read, checked and dispatched in the thread that runs the cycle.

Dispatch by COB-ID: TPDO1, TPDO2, heartbeat and EMCY go into the master's view
of each drive and the health counters; SDO responses go on to canopen's SDO
client; anything else is counted as an unknown id. A frame that fails a check
(length, E2E CRC-8, reserved bits, alive counter) is counted under its
:class:`~berthil.driver.health.RejectReason` and never reaches the state.

Waiting (:meth:`Receiver.wait`):

* **real time** (no idle hook): read until the condition holds or a real-time
  deadline passes. A thread blocked on I/O can only be woken by the OS, so this
  bound is wall-clock time (``time.perf_counter``), not the injected clock.
* **lock-step** (an *idle hook*, e.g. :meth:`EmulatedArm.pump
  <berthil.emulator.runner.EmulatedArm.pump>`): whenever the bus has nothing
  queued, the hook runs the in-process device side in this thread; once it
  reports that it handled nothing, nothing more can come and the wait ends at
  once. Whether the device answered is then decided by the frames, never by a
  clock, so lock-step runs are exactly reproducible.

Time stamps: with ``rx_timestamps`` (a real-time clock) a frame is placed on the
client's clock by its python-can receive stamp (:func:`berthil.bus.frame_age_s`),
so a heartbeat read one period late still has its true age; otherwise (a
simulated clock) a frame arrives at the clock's time when it is read.

Cycle membership: the bus has no SYNC counter, so a TPDO1 belongs to the cycle
in whose collect it is read; frames still queued when the next SYNC is about to
go out are read first (:meth:`Receiver.drain` in ``sync``): a TPDO1 or TPDO2 among
them answers no SYNC the client can name, so it is checked (length, CRC) and counted
late, never taken into the state, and the alive-counter expectation stays (the
drive's next frame skips it as a lost one). A frame forged between two cycles
therefore never reaches the state either.

One TPDO1 per drive and cycle: once a drive's TPDO1 of this cycle is accepted, a
second one is only checked (length, CRC), never decoded into the state. A byte-exact
copy is a duplicate (counted as a repeated counter, harmless); any other valid frame is a
*conflict* (:attr:`RejectReason.CONFLICT`): one of the two is not the drive's (a forged
frame, a stale one released late), so the drive's values go back to those before this
cycle and the drive is not fresh in it.

Plausibility (the codec's checks, :meth:`CycleCodec.decode_feedback_fast_into`): a TPDO1
position outside the encoder's range (half a revolution each way), or further from the
last accepted one than ``max(|v|, |v_prev|) * (t + period) + position_jump_margin_rad``
(t: clock time between the SYNCs of the two frames), is rejected as IMPLAUSIBLE.

Not thread-safe: one thread (the caller's) uses it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import can

from berthil.bus.errors import BusError
from berthil.bus.factory import FrameDrain, FrameReader, frame_drain, frame_reader
from berthil.bus.timestamps import frame_age_s
from berthil.bus.virtual import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, Frame
from berthil.clock import Clock
from berthil.driver.errors import DriveFault, DriverError, FaultReason
from berthil.driver.health import HealthMonitor, RejectReason
from berthil.errors import ProtocolError
from berthil.protocol.codec import (
    CounterStatus,
    CycleCodec,
    NmtState,
    decode_emcy,
    decode_heartbeat,
    emcy_name,
)
from berthil.protocol.ids import (
    COB_ID_EMCY_BASE,
    COB_ID_HEARTBEAT_BASE,
    COB_ID_SDO_RESPONSE_BASE,
    COB_ID_TPDO1_BASE,
    COB_ID_TPDO2_BASE,
)

IdleHook = Callable[[], int]
"""Runs the in-process device side once; returns how many frames it handled or sent
(0: it did nothing, so nothing more will arrive until the master sends)."""
FrameTap = Callable[[float, int, bytes, bool], None]
"""Sees every frame the master sends or receives: (clock time [s], COB-ID, data, is_rx)."""
SdoNotify = Callable[[int, bytearray, float], None]
"""Hands an SDO response to canopen (``canopen.Network.notify``)."""

DLC_SDO = 8
"""Every SDO frame carries 8 data bytes (CiA 301)."""
IDLE_CALL_LIMIT = 100_000
"""Most productive idle-hook calls in one wait: a device side that never goes quiet."""

Values = tuple[list[int], list[int], list[int], list[int], list[float]]
"""Each drive's TPDO1 values: position, velocity, bridge, status, receive time [s]."""

_COUNTER_OK = CounterStatus.OK
_RESYNC = CounterStatus.RESYNC
_SOME_LOST = CounterStatus.OK_SOME_LOST


class DeviceNeverQuiet(DriverError):
    """The idle hook kept producing frames without the master's condition being met."""


class Receiver:
    """Every frame the drives send, read in the caller's thread (see the module docstring).

    Args:
        node_ids: drive node ids, joint order.
        tpdo2_every_n_syncs: TPDO2 period in SYNCs (``bus.tpdo2_every_n_syncs``).
        health: the client's counters (mutated here).
        clock: the client's clock (frame times, ages).
        sdo_notify: where SDO responses go (canopen's network).
        rx_timestamps: place frames on the clock by their python-can receive stamps.
        rad_per_count: each joint's encoder resolution [rad/count], shape (n,).
        period_s: the control period [s].
        position_jump_margin_rad: the margin of the position jump check [rad].
    """

    def __init__(
        self,
        node_ids: Sequence[int],
        *,
        tpdo2_every_n_syncs: int,
        health: HealthMonitor,
        clock: Clock,
        sdo_notify: SdoNotify,
        rx_timestamps: bool,
        rad_per_count: Sequence[float],
        period_s: float,
        position_jump_margin_rad: float,
    ) -> None:
        n = len(node_ids)
        self._n = n
        self.node_ids = tuple(node_ids)
        self.health = health
        self.clock = clock
        self.rx_timestamps = rx_timestamps
        self.sdo_notify = sdo_notify
        self._bus: can.BusABC | None = None
        self._read: FrameReader | None = None
        self._take: FrameDrain | None = None
        self.interface: str | None = None
        self.channel: str | None = None
        self.idle: IdleHook | None = None
        """Lock-step: the in-process device side, run whenever the bus is empty."""
        self.taps: list[FrameTap] = []
        self._tpdo2_n = tpdo2_every_n_syncs
        self._lookup: dict[int, tuple[Callable[[int, bytes, float], None] | None, int]] = {}
        """COB-ID -> (the method that takes the frame in, drive index); ``None``: a TPDO1,
        taken in by :meth:`_dispatch` itself (the cycle's frames, no call each)."""
        for i, node_id in enumerate(self.node_ids):
            self._lookup[COB_ID_TPDO1_BASE + node_id] = (None, i)
            self._lookup[COB_ID_TPDO2_BASE + node_id] = (self._rx_slow, i)
            self._lookup[COB_ID_EMCY_BASE + node_id] = (self._rx_emcy, i)
            self._lookup[COB_ID_HEARTBEAT_BASE + node_id] = (self._rx_heartbeat, i)
            self._lookup[COB_ID_SDO_RESPONSE_BASE + node_id] = (self._rx_sdo, i)
        # The master's view of each drive: the last accepted values, decoded by the
        # protocol's cycle codec straight into its buffers (lists in joint order).
        self.codec = CycleCodec(self.node_ids)
        self._decode_fast = self.codec.decode_feedback_fast_into
        self.codec.set_position_plausibility(
            [round(math.pi / r) for r in rad_per_count],
            [position_jump_margin_rad / r for r in rad_per_count],
        )
        self._period_s = period_s
        self._jump_per_mrad_s_s = [1e-3 / r for r in rad_per_count]
        """[counts per (mrad/s) per s]: how far a velocity moves the position."""
        fast, slow = self.codec.feedback_fast, self.codec.feedback_slow
        self.pos = fast.position_counts
        self.vel = fast.velocity_mrad_s
        self.bridge = fast.bridge_counts
        self.status = fast.status
        self.slow_current = slow.current_ma
        self.statusword = slow.statusword
        self.fast_rx_s = [math.nan] * n
        self.fast_sync_s = [math.nan] * n
        """SYNC time of the cycle each drive's last accepted TPDO1 was read in [s]."""
        self._fast_data: list[bytes | bytearray] = [b""] * n
        """Each drive's TPDO1 accepted in this cycle (to tell a duplicate from a conflict)."""
        self._held: Values = self._copy_values()
        """The TPDO1 values before this cycle (position, velocity, bridge, status, receive
        time), to go back to on a conflict; read only (see :meth:`end_cycle`)."""
        self._held_alive = [0] * n
        self._held_sync_s = [math.nan] * n
        self._begun = 0
        """Cycles begun (never reset)."""
        self._copied_at = -1
        """``_begun`` when :meth:`end_cycle` last copied the values."""
        self._slow_taken = 0
        """TPDO2s decoded into the slow buffers so far."""
        self._slow_copied = 0
        self._slow_copies = (self.slow_current[:], self.statusword[:])
        # Cycle bookkeeping.
        self.cycle = 0
        self.t_sync_s = math.nan
        """Clock time of this cycle's SYNC [s]."""
        self.collecting = False
        """Between a SYNC and its collect: frames read now belong to ``cycle``."""
        self.fast_cycle = [-1] * n
        """The cycle of each drive's last fresh TPDO1."""
        self.taken_cycle = [-1] * n
        """The cycle in which each drive's last TPDO1 was taken (fresh, or then conflicting)."""
        self.conflict_cycle = [-1] * n
        """The cycle in which each drive last sent two different valid TPDO1."""
        self._horizon_s = math.nan
        """This cycle's SYNC time + one period [s] (the jump check's time base)."""
        self.slow_cycle = [-1] * n
        self.slow_due: list[int | None] = [None] * n
        self.lost_budget = [0] * n
        """Cycles without a valid TPDO1 since the last one: a counter skip up to this is ok."""
        self.pending_fast = 0
        self.pending_slow = 0
        # NMT.
        self.bootup = [False] * n
        self.nmt_started = False
        self._hb_operational = [False] * n
        self.events: list[DriveFault] = []
        """Faults seen in frames (EMCY, NMT state) since the last collect."""
        self.oldest_heartbeat_s = math.nan
        """The oldest of the drives' last heartbeat times [s] (``health.drives[i].
        last_heartbeat_s``); NaN while a drive has sent none. Kept on every heartbeat so
        the client's healthy-cycle check reads one number instead of n."""

    @property
    def bus(self) -> can.BusABC | None:
        """The bus read from (set by the client's connect), through its
        :func:`~berthil.bus.frame_drain` (what is queued) and
        :func:`~berthil.bus.frame_reader` (a real-time wait)."""
        return self._bus

    @bus.setter
    def bus(self, bus: can.BusABC | None) -> None:
        self._bus = bus
        self._read = None if bus is None else frame_reader(bus)
        self._take = None if bus is None else frame_drain(bus)

    # ------------------------------------------------------------------ cycle bookkeeping

    def reset_for_start(self) -> None:
        """NMT start: counters, cycle numbers and TPDO2 phase start afresh."""
        n = len(self.node_ids)
        self.codec.reset_alive()
        self.fast_cycle = [-1] * n
        self.taken_cycle = [-1] * n
        self.conflict_cycle = [-1] * n
        self.slow_cycle = [-1] * n
        self.slow_due = [self._tpdo2_n] * n  # a drive counts SYNCs from NMT start
        self.lost_budget = [0] * n
        self.fast_sync_s = [math.nan] * n
        self._hb_operational = [False] * n
        self.cycle = 0
        self.collecting = False
        self.events = []
        self.nmt_started = True

    def begin_cycle(self, t_sync_s: float) -> int:
        """A SYNC is about to go out at clock time ``t_sync_s`` [s]: frames read from now on
        belong to the new cycle."""
        self.cycle += 1
        cycle = self.cycle
        self.t_sync_s = t_sync_s
        self._horizon_s = t_sync_s + self._period_s
        self.collecting = True
        # The copies end_cycle made are the values now if it ran after the last cycle
        # began: TPDO1 values are written only while collecting, which only this sets.
        if self._copied_at != self._begun:
            self._held = self._copy_values()
        self._begun += 1
        self._held_alive[:] = self.codec.feedback_fast.alive
        self._held_sync_s[:] = self.fast_sync_s
        self.pending_fast = self._n
        self.pending_slow = self.slow_due.count(cycle)
        return cycle

    def _copy_values(self) -> Values:
        fast = self.codec.feedback_fast
        return (
            fast.position_counts[:],
            fast.velocity_mrad_s[:],
            fast.bridge_counts[:],
            fast.status[:],
            self.fast_rx_s[:],
        )

    def end_cycle(self) -> tuple[Values, tuple[list[int], list[int]]]:
        """The values the cycle's collect ended with (``collecting`` is false), copied.

        Returns:
            The TPDO1 values (position, velocity, bridge, status, receive time) and the
            TPDO2 values (applied current, statusword), lists in joint order that nothing
            changes afterwards: the cycle's FeedbackSet's. The TPDO1 copies are also what
            the next cycle goes back to on a conflict; the TPDO2 copies are shared by the
            cycles until the next TPDO2 is taken.
        """
        values = self._held = self._copy_values()
        self._copied_at = self._begun
        if self._slow_copied != self._slow_taken:
            self._slow_copies = (self.slow_current[:], self.statusword[:])
            self._slow_copied = self._slow_taken
        return values, self._slow_copies

    def cycle_complete(self) -> bool:
        """Every drive's TPDO1 and every TPDO2 due are in."""
        return self.pending_fast <= 0 and self.pending_slow <= 0

    def all_booted(self) -> bool:
        return all(self.bootup)

    # ------------------------------------------------------------------ reading

    def drain(self) -> int:
        """Read and dispatch every frame already queued (no waiting, no idle hook).

        Raises:
            BusError: receiving failed (operation ``"receive"``).
        """
        take = self._take
        if take is None:
            raise self._not_connected()
        count = 0
        try:
            while frames := take():
                self._dispatch(frames, self.clock.now_s())
                count += len(frames)
        except (can.CanError, OSError, ValueError) as exc:
            raise self._receive_error(exc) from exc
        return count

    def wait(self, done: Callable[[], bool], deadline_s: float) -> bool:
        """Read and dispatch frames until ``done()`` holds; returns ``done()``.

        Args:
            done: the condition, checked after the frames that were queued together
                (each one read in a real-time wait).
            deadline_s: real-time bound (``time.perf_counter`` base) when there is no
                idle hook; with one the wait ends when the hook reports nothing to do.

        Raises:
            BusError: receiving failed (operation ``"receive"``).
            DeviceNeverQuiet: the idle hook never went quiet.
        """
        if done():
            return True
        take, recv = self._take, self._read
        if take is None or recv is None:
            raise self._not_connected()
        dispatch = self._dispatch
        idle = self.idle
        idle_calls = 0
        try:
            while True:
                frames = take()
                if frames:
                    dispatch(frames, self.clock.now_s())
                    if done():
                        return True
                    continue
                if idle is not None:
                    if idle() == 0:
                        return False
                    idle_calls += 1
                    if idle_calls > IDLE_CALL_LIMIT:
                        raise DeviceNeverQuiet(
                            f"the in-process device side handled frames {IDLE_CALL_LIMIT}"
                            " times in one wait without answering"
                        )
                    continue
                left = deadline_s - time.perf_counter()
                if left <= 0.0:
                    return False
                waited = recv(left)
                if waited is None:
                    return done()
                dispatch((waited,), self.clock.now_s())
                if done():
                    return True
        except (can.CanError, OSError, ValueError) as exc:
            raise self._receive_error(exc) from exc

    def _not_connected(self) -> BusError:
        return BusError(self.interface, self.channel, "receive", "not connected")

    def _receive_error(self, exc: BaseException) -> BusError:
        self.health.bus.bus_errors += 1
        return BusError(self.interface, self.channel, "receive", f"{type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ dispatch

    def _dispatch(self, frames: Sequence[Frame], now_s: float) -> None:
        """Classify and take in frames read together at clock time ``now_s``, in bus order;
        never raises on bad input."""
        taps = self.taps
        stamps = self.rx_timestamps
        lookup = self._lookup
        # What the TPDO1s below read, once per call: nothing a frame's dispatch runs (the
        # take-in methods, canopen's SDO client, a tap) starts a cycle or swaps these lists.
        collecting = self.collecting
        cycle = self.cycle
        t_sync_s = self.t_sync_s
        horizon_s = self._horizon_s
        decode = self._decode_fast
        drives = self.health.drives
        taken_cycle = self.taken_cycle
        fast_cycle = self.fast_cycle
        lost_budget = self.lost_budget
        fast_rx_s = self.fast_rx_s
        fast_sync_s = self.fast_sync_s
        fast_data = self._fast_data
        jump_per_mrad_s_s = self._jump_per_mrad_s_s
        for timestamp, cob_id, data, flags in frames:
            t = now_s - frame_age_s(timestamp) if stamps else now_s
            if taps:
                for tap in taps:
                    tap(t, cob_id, data, True)
            if not flags:
                entry = lookup.get(cob_id)
            elif flags & FLAG_ERROR:
                self.health.bus.error_frames += 1
                continue
            elif flags & (FLAG_EXTENDED | FLAG_REMOTE):
                entry = None
            else:
                entry = lookup.get(cob_id)
            if entry is None:
                self.health.bus.unknown_id += 1
                continue
            take, i = entry
            if take is not None:
                take(i, data, t)
                continue
            # A TPDO1 (what every cycle brings n of): taken in here.
            if not collecting:
                self._rx_late(i, data, fast=True)
                continue
            if taken_cycle[i] == cycle:
                self._rx_fast_again(i, data)
                continue
            h = drives[i]
            lost = lost_budget[i]
            try:
                verdict = decode(i, data, lost, (horizon_s - fast_sync_s[i]) * jump_per_mrad_s_s[i])
            except ProtocolError as exc:
                h.reject(exc.reason or RejectReason.MALFORMED)
                continue
            reason = verdict.reason
            if reason is not _COUNTER_OK:  # (OK: the counter expected, accepted)
                if not verdict.accepted:
                    h.reject(verdict.reject or RejectReason.MALFORMED)
                    continue
                if reason is _SOME_LOST:
                    h.accepted_after_loss += 1
                elif reason is _RESYNC:
                    h.resyncs += 1
            if lost:
                lost_budget[i] = 0
            fast_rx_s[i] = t
            fast_sync_s[i] = t_sync_s
            h.accepted_fast += 1
            h.last_valid_rx_s = t
            fast_cycle[i] = taken_cycle[i] = cycle
            fast_data[i] = data
            self.pending_fast -= 1

    def _rx_sdo(self, i: int, data: bytes, t: float) -> None:
        if len(data) == DLC_SDO:
            self.sdo_notify(COB_ID_SDO_RESPONSE_BASE + self.node_ids[i], bytearray(data), t)
        else:  # canopen's SDO client would fail on it, or take it as an answer later
            self.health.drives[i].reject(RejectReason.WRONG_LENGTH)

    def _rx_late(self, i: int, data: bytes, *, fast: bool) -> None:
        """A TPDO1 / TPDO2 read outside any collect: checked and counted, not taken."""
        try:
            if fast:
                self.codec.verify_feedback_fast(i, data)
            else:
                self.codec.verify_feedback_slow(i, data)
        except ProtocolError as exc:
            self.health.drives[i].reject(exc.reason or RejectReason.MALFORMED)
            return
        self.health.bus.late_frames += 1

    def _rx_fast_again(self, i: int, data: bytes) -> None:
        """A second TPDO1 of drive ``i`` in this cycle: a duplicate, a conflict or junk."""
        h = self.health.drives[i]
        try:
            self.codec.verify_feedback_fast(i, data)
        except ProtocolError as exc:
            h.reject(exc.reason or RejectReason.MALFORMED)
            return
        if self.fast_cycle[i] == self.cycle and data == self._fast_data[i]:
            h.reject(RejectReason.REPEATED_COUNTER)  # the same frame twice (CAN re-reception)
            return
        h.reject(RejectReason.CONFLICT)
        if self.conflict_cycle[i] == self.cycle:
            return
        # Two different valid frames: neither is trusted; back to the values before this
        # cycle. The drive is not fresh, the counter expectation stays where it is.
        self.conflict_cycle[i] = self.cycle
        self.fast_cycle[i] = -1
        fast, held = self.codec.feedback_fast, self._held
        fast.position_counts[i] = held[0][i]
        fast.velocity_mrad_s[i] = held[1][i]
        fast.bridge_counts[i] = held[2][i]
        fast.status[i] = held[3][i]
        fast.alive[i] = self._held_alive[i]
        self.fast_rx_s[i] = held[4][i]
        self.fast_sync_s[i] = self._held_sync_s[i]

    def _rx_slow(self, i: int, data: bytes, t: float) -> None:
        h = self.health.drives[i]
        if not self.collecting:
            self._rx_late(i, data, fast=False)
            return
        try:
            verdict = self.codec.decode_feedback_slow_into(i, data)
        except ProtocolError as exc:
            h.reject(exc.reason or RejectReason.MALFORMED)
            return
        if not verdict.accepted:
            h.reject(verdict.reject or RejectReason.MALFORMED)
            return
        self._slow_taken += 1
        h.accepted_slow += 1
        h.missed_slow_streak = 0
        h.last_valid_rx_s = t
        cycle = self.cycle
        if self.slow_cycle[i] != cycle:
            self.slow_cycle[i] = cycle
            if self.slow_due[i] == cycle:
                self.pending_slow -= 1
        self.slow_due[i] = cycle + self._tpdo2_n

    def _rx_heartbeat(self, i: int, data: bytes, t: float) -> None:
        node_id = self.node_ids[i]
        h = self.health.drives[i]
        try:
            state = decode_heartbeat(node_id, data).state
        except ProtocolError as exc:
            h.reject(exc.reason or RejectReason.MALFORMED)
            return
        h.heartbeats += 1
        h.last_heartbeat_s = t
        beats = [d.last_heartbeat_s for d in self.health.drives]
        self.oldest_heartbeat_s = math.nan if any(map(math.isnan, beats)) else min(beats)
        h.last_valid_rx_s = t
        h.heartbeat_state = state
        if state == NmtState.BOOT_UP:
            self.bootup[i] = True
        if not self.nmt_started:
            return
        if state == NmtState.OPERATIONAL:
            self._hb_operational[i] = True
        elif state == NmtState.BOOT_UP or self._hb_operational[i]:
            self.events.append(
                DriveFault(
                    node_id,
                    FaultReason.NMT_STATE,
                    f"heartbeat reports NMT state {NmtState(state).name}",
                    t_s=t,
                )
            )

    def _rx_emcy(self, i: int, data: bytes, t: float) -> None:
        node_id = self.node_ids[i]
        h = self.health.drives[i]
        try:
            emcy = decode_emcy(node_id, data)
        except ProtocolError as exc:
            h.reject(exc.reason or RejectReason.MALFORMED)
            return
        h.emergencies += 1
        h.last_emcy_code = emcy.error_code
        h.last_valid_rx_s = t
        if emcy.error_code != 0:
            self.events.append(
                DriveFault(
                    node_id,
                    FaultReason.EMERGENCY,
                    f"EMCY {emcy_name(emcy.error_code)}, error register"
                    f" 0x{emcy.error_register:02X}",
                    error_code=emcy.error_code,
                    t_s=t,
                )
            )


__all__ = ["IDLE_CALL_LIMIT", "DeviceNeverQuiet", "FrameTap", "IdleHook", "Receiver", "SdoNotify"]
