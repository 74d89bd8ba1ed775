"""The real-time session: a control thread paced by a monotonic deadline.

:class:`RealtimeSession` runs the :class:`~berthil.driver.DriveClient` in the
caller's thread (the control thread) against drives that run on their own:

* ``emulator="thread"``: the emulated arm in a thread of this process
  (:meth:`EmulatedArm.start <berthil.emulator.runner.EmulatedArm.start>`, real-time
  mode: the physics follows the clock, a SYNC is answered with the latest state);
* ``emulator="external"``: nothing in-process. The drives are another process (e.g.
  ``berthil emulate`` on a cross-process bus profile) or the robot (SocketCAN);
  the session only opens ``bus:``.

Pacing: cycle *k*'s SYNC is due at the first cycle's SYNC time + *k* periods
(:meth:`Clock.sleep_until <berthil.clock.Clock.sleep_until>`). The wait for a
cycle's feedback is bounded by ``driver.feedback_timeout_s`` (real time, from the
SYNC). The deadline monitor (:attr:`RealtimeSession.deadline`,
:mod:`berthil.session.deadline`) records each SYNC's lateness; a cycle more than a
whole period late re-anchors the schedule (an overrun: the lost periods are not
made up with a burst of SYNCs).

GIL: a wake-up of the control thread waits until any other Python thread of the
process gives up the interpreter lock: when it blocks, or after
``sys.getswitchinterval()`` (5 ms by default). The emulator thread blocks often
(it matters little), but a thread that computes without pause (e.g. encoding
telemetry) delays every cycle by about one switch interval: measured with such a
thread, 99 % of cycles late at 5 ms, 11 % at 0.2 ms (``tools/bench_realtime.py``).
The session sets the switch interval to ``session.gil_switch_interval_s`` (0.2 ms)
while it runs and restores it in :meth:`close`. Keep heavy work out of the control
process's other threads.

Scheduling: :meth:`start` puts the control thread (the caller's) under ``SCHED_FIFO``
at ``session.realtime_priority`` (50) and the emulator thread one above (the drives
answer first, as real ones do) where the process may (:mod:`berthil.scheduling`; a
warning otherwise), so other processes on the machine do not delay their wake-ups;
:meth:`close` gives the caller's thread its scheduling back.
Before bring-up it also collects garbage once and freezes the heap
(:func:`~berthil.scheduling.freeze_heap`: a full collection of the whole heap takes
~20 ms, longer than a drive's command watchdog at 1 kHz); :meth:`close` thaws it.

An emulator thread that died raises :class:`EmulatorDeadError` at the next step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from berthil.clock import Clock, MonotonicClock
from berthil.driver.client import DriveClient
from berthil.drives import DriveSet
from berthil.paths import resolve
from berthil.scheduling import RealtimePhase, emulator_priority
from berthil.session.base import (
    EmulatorDeadError,
    SessionError,
    claim_virtual_channel,
    release_virtual_channel,
)
from berthil.session.deadline import DeadlineMonitor, DeadlineStats

if TYPE_CHECKING:
    import can
    import numpy.typing as npt

    from berthil.config.schema import BerthilConfig
    from berthil.driver.health import HealthSnapshot
    from berthil.driver.receive import FrameTap
    from berthil.driver.types import FeedbackSet
    from berthil.emulator.runner import EmulatedArm

EmulatorPlace = Literal["thread", "external"]


class RealtimeSession:
    """The arm in real time (see the module docstring).

    Args:
        cfg: the whole config (``bus`` names the bus both ends are on).
        emulator: ``"thread"`` (an emulated arm in this process) or ``"external"``.
        clock: pacing and ages (default: :class:`~berthil.clock.MonotonicClock`).
        bus: an open python-can bus for the master (kept open by :meth:`close`);
            default: opened from ``cfg.bus``.
    """

    def __init__(
        self,
        cfg: BerthilConfig,
        *,
        emulator: EmulatorPlace = "thread",
        clock: Clock | None = None,
        bus: can.BusABC | None = None,
    ) -> None:
        if emulator not in ("thread", "external"):
            raise SessionError(f"emulator must be 'thread' or 'external', got {emulator!r}")
        self.cfg = cfg
        self.period_s: float = 1.0 / cfg.bus.control_rate_hz
        """Control period [s]."""
        self.drives: DriveSet = DriveSet.load(resolve(cfg.drives.params_path))
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.deadline = DeadlineMonitor(
            cfg.session.late_threshold_fraction * self.period_s, self.period_s
        )
        """Late cycles and their lateness."""
        self.arm: EmulatedArm | None = None
        """The emulated drives (``emulator="thread"``), else ``None``."""
        self._claimed: str | None = None
        if emulator == "thread" and cfg.bus.interface == "virtual" and cfg.bus.channel:
            claim_virtual_channel(cfg.bus.channel)
            self._claimed = cfg.bus.channel
        try:
            if emulator == "thread":
                from berthil.emulator.runner import EmulatedArm

                self.arm = EmulatedArm(cfg, mode="realtime", clock=MonotonicClock())
            self.client: DriveClient = DriveClient.from_config(cfg, clock=self.clock, bus=bus)
            """The master (``sdo_read``, state, faults)."""
        except BaseException:
            self._release_channel()
            raise
        self._t_next_s = 0.0
        self._started = False
        self._closed = False
        self._phase = RealtimePhase(
            priority=cfg.session.realtime_priority,
            gil_switch_interval_s=cfg.session.gil_switch_interval_s,
            what="control thread",
        )

    @classmethod
    def from_config(
        cls, cfg: BerthilConfig, *, emulator: EmulatorPlace = "thread", clock: Clock | None = None
    ) -> RealtimeSession:
        """A session for ``cfg`` (see the class)."""
        return cls(cfg, emulator=emulator, clock=clock)

    # ------------------------------------------------------------------ the cycle

    def start(self) -> FeedbackSet:
        """Start the emulator thread (if any), bring the drives up (NMT, SDO, start, enable).

        Returns:
            The first ENABLED cycle's feedback; its commands are the next :meth:`step`'s.
        """
        self._check_usable()
        if self._started:
            raise SessionError("start() was already called")
        self._started = True
        self._phase.enter()
        if self.arm is not None:
            self.arm.start(thread_priority=emulator_priority(self._phase.priority))
        fb = self.client.bring_up()
        self._t_next_s = fb.t_sync_s
        self.deadline.reset()
        return fb

    def step(self, current_ma: npt.ArrayLike) -> FeedbackSet:
        """Send ``current_ma`` (shape (n,) [mA]) for the cycle just read, wait for the next
        deadline, run the next cycle (SYNC, its feedback within ``feedback_timeout_s``).

        Raises:
            EmulatorDeadError: the emulator thread has died.
            CommandError: NaN, inf or the wrong shape (0 mA went out; no cycle was run).
        """
        self._check_usable()
        client = self.client
        client.send_commands(current_ma)
        self._t_next_s += self.period_s
        self.clock.sleep_until(self._t_next_s)
        client.sync()
        t_sync = client.last_sync_s
        if self.deadline.record(t_sync - self._t_next_s):
            self._t_next_s = t_sync  # an overrun: re-anchor instead of bursting SYNCs
        return client.collect()

    def deadline_stats(self) -> DeadlineStats:
        """Late cycles and lateness percentiles so far."""
        return self.deadline.stats()

    def stop(self) -> None:
        """0 mA with enable off for ``driver.stop_cycles`` cycles (state STOPPED)."""
        self._check_usable()
        self.client.stop()

    def reenable(self) -> FeedbackSet:
        """Clear latched faults and enable again (:meth:`DriveClient.reenable`)."""
        self._check_usable()
        fb = self.client.reenable()
        self._t_next_s = fb.t_sync_s
        return fb

    def sdo_read(self, node_id: int, index: int, subindex: int = 0) -> int:
        """Read an object of a drive by SDO between two cycles (one round trip)."""
        self._check_usable()
        return self.client.sdo_read(node_id, index, subindex)

    def health(self) -> HealthSnapshot:
        return self.client.health()

    def add_frame_tap(self, tap: FrameTap) -> None:
        """``tap(t_s, cob_id, data, is_rx)`` for every frame the master sends or receives;
        ``t_s`` is the session clock's time (receive stamps for received frames) [s]."""
        self.client.add_frame_tap(tap)

    def close(self) -> None:
        """Stop the arm (if cycling), drives pre-operational, bus released, emulator thread
        stopped, switch interval and the caller's scheduling restored; safe twice.

        Raises:
            the error that stopped the emulator thread, if any (after closing).
        """
        if self._closed:
            return
        self._closed = True
        try:
            self.client.shutdown()
        finally:
            try:
                if self.arm is not None:
                    self.arm.close()
            finally:
                self._release_channel()
                self._phase.exit()

    def _release_channel(self) -> None:
        if self._claimed is not None:
            release_virtual_channel(self._claimed)
            self._claimed = None

    def _check_usable(self) -> None:
        if self._closed:
            raise SessionError("the session is closed")
        arm = self.arm
        if self._started and arm is not None and not arm.running:
            raise EmulatorDeadError(
                self.client.cycle,
                f"the emulator thread stopped: {arm.error!r}" if arm.error else "thread stopped",
            ) from arm.error

    def __enter__(self) -> RealtimeSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["EmulatorPlace", "RealtimeSession"]
