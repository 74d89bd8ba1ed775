"""The emulated arm on a python-can bus: in a thread of its own, or pumped by the caller.

:class:`EmulatedArm` puts a :class:`~berthil.emulator.node.BusNode` (drives, SDO
servers, physics) on one bus and serialises everything it does under one lock:

* ``start()`` opens the bus (``bus:`` config, no driver-side filters; the drives'
  own filters instead), switches the drives on (boot-up heartbeats) and runs a thread:

  - lock-step (``emulator.mode: lockstep``): the thread handles frames as they
    arrive; each SYNC advances the physics one period. Time is simulated time.
  - real time (``realtime``): the thread steps the physics every control period by
    the injected clock and answers SYNCs with the latest readings in between.
    Drive time is clock time since power-on.

* ``pump()`` does the same work in the caller's thread, for a single-threaded loop: it
  handles every frame already queued (answering each at once) and returns how many it
  handled. :class:`~berthil.session.LockstepSession` hands it to the master as its idle
  hook, so bring-up (NMT, SDO) and cycling all run in one thread with no emulator
  thread at all. ``stop()`` a running thread before pumping (the drives keep their
  state).

Ground truth goes to the subscribers of :attr:`EmulatedArm.truth` (never on the bus);
faults are injected through :attr:`EmulatedArm.faults` at run time or scripted in
``emulator.faults``.

Interpreter exit: an arm whose thread still runs when the interpreter exits (a script
that never called ``close()``, e.g. one that opened ``can.Bus(interface="berthil")``
and returned) is stopped and closed by an :mod:`atexit` hook, before Python tears the
modules down under a thread that is still stepping MuJoCo (which crashed such exits).
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import math
import sys
import threading
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol

import can

from berthil.bus.factory import (
    FrameDrain,
    FrameReader,
    FrameSender,
    frame_drain,
    frame_reader,
    frame_sender,
    open_bus,
)
from berthil.bus.filters import master_to_drive_filters
from berthil.clock import Clock, MonotonicClock
from berthil.emulator.drive import DriveSdoParams, DriveStats
from berthil.emulator.errors import EmulatorError, EmulatorStoppedError
from berthil.emulator.faults import FaultInjector, FaultStats
from berthil.emulator.node import BusNode
from berthil.emulator.publish import TruthPublisher, TruthSink
from berthil.emulator.sensors import SensorReadings
from berthil.emulator.simulation import ArmSimulation
from berthil.emulator.truth import GroundTruth
from berthil.errors import ConfigError
from berthil.paths import resolve
from berthil.scheduling import set_realtime

if TYPE_CHECKING:
    from collections.abc import Callable

    from berthil.config.schema import BerthilConfig

Mode = Literal["lockstep", "realtime"]
IDLE_WAIT_S = 0.02
"""Longest receive wait of the thread: bounds how long stop() takes [s]."""


class EmulatorBusError(EmulatorError):
    """The emulator could not send on (or receive from) its bus.

    Attributes:
        operation: ``"send"`` or ``"receive"``.
        frame_id: the CAN identifier being sent, or ``None``.
        channel: the bus channel, as python-can names it.
    """

    def __init__(
        self, operation: str, reason: str, *, frame_id: int | None = None, channel: str = ""
    ) -> None:
        self.operation = operation
        self.frame_id = frame_id
        self.channel = channel
        frame = f" frame 0x{frame_id:03X}" if frame_id is not None else ""
        super().__init__(f"emulator bus {channel!r}: {operation}{frame} failed: {reason}")


@dataclass(frozen=True, slots=True)
class DriveStatus:
    """A snapshot of one emulated drive."""

    node_id: int
    nmt_state: int
    operation_enabled: bool
    fault: bool
    watchdog_expired: bool
    current_limit_active: bool
    status: int
    statusword: int
    errors: tuple[int, ...]
    error_register: int
    setpoint_ma: int
    heartbeat_muted: bool
    params: DriveSdoParams
    stats: DriveStats


@dataclass(frozen=True, slots=True)
class ArmStats:
    """What the emulated arm has done so far."""

    cycles: int
    """SYNCs received."""
    frames_received: int
    """Every frame the drives were handed, of any kind (error, remote, extended included)."""
    frames_sent: int
    unknown_frames: int
    malformed_frames: int
    overruns: int
    """Real time: control periods dropped because the runner was late."""
    time_s: float
    """Emulator time [s]."""
    sim_time_s: float
    """Simulated physics time [s]."""
    faults: FaultStats
    truth_published: int


class EmulatedArm:
    """The emulated BERT II arm on a CAN bus (see the module docstring).

    Args:
        cfg: the whole config (``bus``, ``drives``, ``model``, ``emulator``).
        mode: overrides ``emulator.mode``.
        clock: real-time pacing (default: :class:`~berthil.clock.MonotonicClock`).
        bus: an open python-can bus to use (not shut down by :meth:`close`); default:
            opened from ``cfg.bus`` by :meth:`open`.
        simulation: the physics (default: built from ``cfg``).
        auto_operational: overrides ``emulator.auto_operational``.

    Raises:
        ConfigError: node ids do not match the emulated joints, or a scripted fault
            names a node id that is not on the bus.
    """

    def __init__(
        self,
        cfg: BerthilConfig,
        *,
        mode: Mode | None = None,
        clock: Clock | None = None,
        bus: can.BusABC | None = None,
        simulation: ArmSimulation | None = None,
        auto_operational: bool | None = None,
    ) -> None:
        ecfg = cfg.emulator
        self.cfg = cfg
        self.mode: Mode = ecfg.mode if mode is None else mode
        if self.mode not in ("lockstep", "realtime"):
            raise EmulatorError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.simulation = simulation if simulation is not None else ArmSimulation.from_config(cfg)
        node_ids = tuple(cfg.bus.node_ids)
        if len(node_ids) != self.simulation.n:
            raise ConfigError(
                "config",
                "bus.node_ids",
                f"{len(node_ids)} node ids {list(node_ids)} for {self.simulation.n} emulated"
                f" joints {list(self.simulation.joint_names)}",
            )
        _check_fault_nodes(cfg, node_ids)
        self._t0_s: float | None = None
        self._lockstep = self.mode == "lockstep"
        self.faults = FaultInjector.from_config(ecfg.faults, self.time_s, node_ids)
        """Fault injection at run time (thread-safe); scripted faults are already in."""
        self.truth = TruthPublisher(ecfg.truth.rate_hz)
        """Ground-truth publication: ``arm.truth.subscribe(sink)``."""
        self.node = BusNode(
            self.simulation,
            node_ids,
            eds_path=resolve(ecfg.eds_path),
            lockstep=self._lockstep,
            # lock-step: the physics time, read with no Python frame (once per command)
            time_s=(
                functools.partial(getattr, self.simulation.plant, "time_s")
                if self._lockstep
                else self.time_s
            ),
            send=self._bus_send,
            injector=self.faults,
            truth=self.truth,
            auto_operational=(
                ecfg.auto_operational if auto_operational is None else auto_operational
            ),
            command_max_lost_frames=ecfg.command_max_lost_frames,
        )
        self.node_ids = node_ids
        self._bus = bus
        self._tx: FrameSender | None = frame_sender(bus) if bus is not None else None
        self._rx: FrameReader | None = frame_reader(bus) if bus is not None else None
        self._take: FrameDrain | None = frame_drain(bus) if bus is not None else None
        self._owns_bus = bus is None
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._powered = False
        self._closed = False
        self._next_tick_s = math.inf
        self._max_catch_up = ecfg.realtime_max_catch_up_periods
        self.overruns = 0
        self._thread_priority: int | None = None
        self.error: BaseException | None = None
        """What stopped the thread, if anything did. From then on every call that needs the
        emulator (pump, readings, truth, status, start, stop) raises
        :class:`~berthil.emulator.errors.EmulatorStoppedError`; close() raises it once."""

    # ------------------------------------------------------------------ time

    def time_s(self) -> float:
        """Emulator time [s]: lock-step simulated time; real time: clock since power-on."""
        if self._lockstep:
            return self.simulation.time_s
        if self._t0_s is None:
            return 0.0
        return self.clock.now_s() - self._t0_s

    @property
    def period_s(self) -> float:
        """The control period [s]."""
        return self.simulation.control_period_s

    # ------------------------------------------------------------------ bus and thread

    @property
    def bus(self) -> can.BusABC | None:
        return self._bus

    @property
    def running(self) -> bool:
        """The thread is running."""
        return self._thread is not None and self._thread.is_alive()

    def open(self) -> EmulatedArm:
        """Open the bus (unless given) and switch the drives on; idempotent."""
        if self._closed:
            raise EmulatorError("the emulated arm is closed")
        if self._bus is None:
            bus = open_bus(self.cfg.bus, filters=False)
            bus.set_filters(master_to_drive_filters(self.node_ids))
            self._bus = bus
            self._tx = frame_sender(bus)
            self._rx = frame_reader(bus)
            self._take = frame_drain(bus)
        if self._powered:
            return self
        with self._lock:
            if not self._powered:
                self._powered = True
                self._t0_s = self.clock.now_s()
                self._next_tick_s = self._t0_s + self.period_s
                self.node.power_on()
        return self

    def start(self, *, thread_priority: int | None = None) -> EmulatedArm:
        """:meth:`open`, then run the emulator in a thread (daemon); returns ``self``.

        Args:
            thread_priority: ``SCHED_FIFO`` priority (1–99) of the thread, as a drive's
                firmware runs ahead of everything else; ``None``: the default scheduler.
                Not allowed here: a warning, and the default scheduler
                (:func:`berthil.scheduling.set_realtime`).
        """
        self.open()
        if self.running:
            return self
        self._raise_error()
        self._stop.clear()
        self._thread_priority = thread_priority
        self._thread = threading.Thread(
            target=self._run, name=f"berthil-emulator-{self.mode}", daemon=True
        )
        close_at_exit(self)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (the bus stays open, the drives keep their state).

        Raises:
            the error that stopped the thread, if any.
        """
        thread = self._thread
        if thread is not None:
            self._stop.set()
            thread.join(5.0)
            if thread.is_alive():
                raise EmulatorError("the emulator thread did not stop within 5 s")
            self._thread = None
        self._raise_error()

    def close(self) -> None:
        """Stop the thread and release the bus if this arm opened it; safe twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stop()
        finally:
            if self._owns_bus and self._bus is not None:
                self._bus.shutdown()

    shutdown = close

    def __enter__(self) -> EmulatedArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _raise_error(self) -> None:
        """Raise at once if the thread died (the arm stays dead)."""
        error = self.error
        if error is not None:
            raise EmulatorStoppedError(error) from error

    # ------------------------------------------------------------------ pumping

    def pump(self, timeout_s: float = 0.0) -> int:
        """Handle every frame already received (waiting up to ``timeout_s`` for the first).

        Real time: also steps the physics for every control period due by the clock, and
        handles what comes in meanwhile. Lock-step: what was queued when it was called (the
        caller's thread runs both ends, so nothing comes in meanwhile).

        Returns:
            The number of frames handled.

        Raises:
            EmulatorError: the thread is running (stop() it first), or the arm is closed.
        """
        if self.error is not None:
            self._raise_error()
        if self._thread is not None and self._thread.is_alive():
            raise EmulatorError("pump() while the emulator thread runs: stop() it first")
        if not self._powered or self._closed:
            self.open()
        take = self._take
        if take is None:  # set with the bus
            raise EmulatorError("the emulated arm has no bus: open() it first")
        handled = 0
        lock = self._lock
        # acquire / release, not ``with``: the with statement's __enter__ and __exit__
        # lookups cost more than the lock itself, once per cycle in lock-step
        lock.acquire()
        try:
            lockstep = self._lockstep
            if not lockstep:
                self._tick_due()
            try:
                frames = take()  # everything queued now, in bus order
                if not frames and timeout_s > 0.0:
                    first = self._reader()(timeout_s)
                    frames = [] if first is None else [first, *take()]
                if lockstep:  # the whole batch in one call (a cycle's RPDO1s and SYNC); the
                    if frames:  # caller's thread runs both ends: nothing came in meanwhile
                        handled = self.node.handle_frames(frames)
                else:
                    handle_frames = self.node.handle_frames
                    while frames:  # real time: the clock's periods are stepped between frames
                        for frame in frames:
                            handled += handle_frames((frame,))
                            self._tick_due()
                        frames = take()  # what came in meanwhile
            except can.CanError as exc:
                raise EmulatorBusError(
                    "receive",
                    f"{type(exc).__name__}: {exc}",
                    channel=str(self._require_bus().channel_info),
                ) from exc
        finally:
            lock.release()
        return handled

    def _reader(self) -> FrameReader:
        if self._rx is None:
            raise EmulatorError("the emulated arm has no bus: open() it first")
        return self._rx

    def _require_bus(self) -> can.BusABC:
        if self._bus is None:
            raise EmulatorError("the emulated arm has no bus: open() it first")
        return self._bus

    def _recv(self, bus: can.BusABC, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for one frame and handle it (under the lock)."""
        recv = self._reader()
        try:
            frame = recv(timeout_s)
        except can.CanError as exc:
            raise EmulatorBusError(
                "receive", f"{type(exc).__name__}: {exc}", channel=str(bus.channel_info)
            ) from exc
        if frame is not None:
            with self._lock:
                self.node.handle_frames((frame,))

    def _tick_due(self) -> float:
        """Real time: step every period due by the clock; returns the next tick time."""
        now = self.clock.now_s()
        period = self.period_s
        if now < self._next_tick_s:
            return self._next_tick_s
        behind = int((now - self._next_tick_s) / period) + 1
        steps = min(behind, self._max_catch_up)
        for _ in range(steps):
            self.node.step_physics()
        self.overruns += behind - steps
        self._next_tick_s += behind * period
        return self._next_tick_s

    def _run(self) -> None:
        set_realtime(self._thread_priority, what="emulator thread")
        bus = self._require_bus()
        stop = self._stop
        lock = self._lock
        try:
            if self._lockstep:
                while not stop.is_set():
                    self._recv(bus, IDLE_WAIT_S)
            else:
                clock = self.clock
                while not stop.is_set():
                    with lock:
                        next_tick = self._tick_due()
                    wait = min(max(next_tick - clock.now_s(), 0.0), IDLE_WAIT_S)
                    self._recv(bus, wait)
        except BaseException as exc:  # noqa: BLE001  (kept in .error, raised by stop()/close())
            self.error = exc

    def _bus_send(self, cob_id: int, data: bytes) -> None:
        tx = self._tx
        if tx is None:
            raise EmulatorBusError("send", "no bus open", frame_id=cob_id)
        try:
            tx(cob_id, data)
        except can.CanError as exc:
            raise EmulatorBusError(
                "send", f"{type(exc).__name__}: {exc}", frame_id=cob_id, channel=str(self._bus)
            ) from exc

    # ------------------------------------------------------------------ inspection

    @contextlib.contextmanager
    def locked(self) -> Iterator[ArmSimulation]:
        """Hold the emulator still and use it (world events, reset): ``with arm.locked() as em``."""
        self._raise_error()
        with self._lock:
            yield self.simulation

    def readings(self) -> SensorReadings:
        """What the drives report now (the last physics period's readings)."""
        self._raise_error()
        with self._lock:
            return self.node.readings

    def truth_now(self) -> GroundTruth:
        """A ground-truth snapshot now (bypasses the rate limit; for tests and tools)."""
        self._raise_error()
        with self._lock:
            return self.simulation.truth()

    def subscribe_truth(self, sink: TruthSink | Callable[[GroundTruth], None]) -> TruthSink:
        """Receive rate-limited ground truth (``emulator.truth.rate_hz``) in the emulator's
        thread; see :class:`~berthil.emulator.publish.TruthQueue`."""
        return self.truth.subscribe(sink)

    def status(self, node_id: int) -> DriveStatus:
        """A snapshot of the drive with node id ``node_id``."""
        self._raise_error()
        with self._lock:
            d = self.node.drive(node_id)
            return DriveStatus(
                node_id=d.node_id,
                nmt_state=int(d.nmt_state),
                operation_enabled=d.operation_enabled,
                fault=d.fault,
                watchdog_expired=d.watchdog_expired,
                current_limit_active=d.current_limit_active,
                status=d.status,
                statusword=d.statusword,
                errors=d.errors,
                error_register=d.error_register,
                setpoint_ma=d.setpoint_ma,
                heartbeat_muted=d.heartbeat_muted,
                params=d.params.copy(),
                stats=DriveStats(
                    commands_valid=d.stats.commands_valid,
                    commands_rejected=dict(d.stats.commands_rejected),
                    syncs=d.stats.syncs,
                    heartbeats_sent=d.stats.heartbeats_sent,
                    emcy_sent=d.stats.emcy_sent,
                    watchdog_trips=d.stats.watchdog_trips,
                    fault_resets=d.stats.fault_resets,
                ),
            )

    def stats(self) -> ArmStats:
        with self._lock:
            node = self.node
            f = self.faults.stats
            return ArmStats(
                cycles=node.cycle,
                frames_received=node.frames_received,
                frames_sent=node.frames_sent,
                unknown_frames=node.unknown_frames,
                malformed_frames=node.malformed_frames,
                overruns=self.overruns,
                time_s=self.time_s(),
                sim_time_s=self.simulation.time_s,
                faults=FaultStats(**vars(f)),
                truth_published=self.truth.published,
            )


class _Closable(Protocol):
    def close(self) -> None: ...


_close_at_exit: weakref.WeakSet[_Closable] = weakref.WeakSet()


def close_at_exit(thing: _Closable) -> None:
    """Call ``thing.close()`` at interpreter exit if it is still alive then (safe twice):
    emulator threads must stop before Python tears its modules down under them."""
    _close_at_exit.add(thing)


@atexit.register
def _close_everything_at_exit() -> None:
    for thing in list(_close_at_exit):
        try:
            thing.close()
        except Exception as exc:  # noqa: BLE001  (reported: at exit nobody else can)
            print(f"berthil: closed at interpreter exit: {exc}", file=sys.stderr)


def _check_fault_nodes(cfg: BerthilConfig, node_ids: tuple[int, ...]) -> None:
    faults = cfg.emulator.faults
    known = set(node_ids)
    groups: dict[str, tuple[object, ...]] = {
        "drop": faults.drop,
        "delay": faults.delay,
        "duplicate": faults.duplicate,
        "corrupt": faults.corrupt,
        "bridges": faults.bridges,
        "drive_faults": faults.drive_faults,
        "power_cycles": faults.power_cycles,
        "heartbeat_loss": faults.heartbeat_loss,
    }
    for name, entries in groups.items():
        for k, entry in enumerate(entries):
            ids = getattr(entry, "node_ids", None)
            if ids is None:
                ids = (entry.node_id,)  # type: ignore[attr-defined]
                key = f"emulator.faults.{name}[{k}].node_id"
            else:
                key = f"emulator.faults.{name}[{k}].node_ids"
            unknown = [n for n in ids if n not in known]
            if unknown:
                raise ConfigError(
                    "config", key, f"node id(s) {unknown} are not on the bus {list(node_ids)}"
                )


__all__ = ["ArmStats", "DriveStatus", "EmulatedArm", "EmulatorBusError", "Mode", "close_at_exit"]
