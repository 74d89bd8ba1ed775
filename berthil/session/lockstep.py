"""Master and emulator in one thread, cycle by cycle: the deterministic lock-step session.

:class:`LockstepSession` puts a :class:`~berthil.driver.DriveClient` and an
:class:`~berthil.emulator.runner.EmulatedArm` (lock-step mode) on one python-can
``virtual`` channel and runs both in the caller's thread. There is no emulator
thread: whenever the client would wait for frames (boot-up, SDO response, a
cycle's feedback) it runs the emulator instead (the client's idle hook is
:meth:`EmulatedArm.pump <berthil.emulator.runner.EmulatedArm.pump>`), which
handles every frame queued for it and answers at once. So:

* each SYNC advances the physics by exactly one control period, with the
  commands the drives latched at that SYNC;
* a cycle's feedback is fresh when the emulator answered that SYNC (a dropped
  frame, a silent drive, a stopped node) and held otherwise, decided by the
  frames and never by a wall-clock wait: a run is exactly reproducible from its
  config (seeds included), frame for frame;
* time is simulated: the client's clock is a :class:`~berthil.clock.ManualClock`
  moved one period per cycle, the emulator's time is its physics time.

A closed, crashed or failing emulator raises :class:`EmulatorDeadError` at the
first call that needs it (nothing in lock-step ever waits).

Frames go over the channel ``bus.channel`` (or the one given), so an
independent ``can.Bus(interface="virtual", channel=...)`` in the same process
sees every frame of both ends (e.g. a frame counter or ``can.Logger``).

Use::

    with LockstepSession.from_config(cfg) as session:
        fb = session.start()                         # bring-up: first ENABLED cycle
        session.world.push([0.0, 3.0, 0.0], duration_s=0.5)   # [N] on the hand
        for _ in range(1000):
            fb = session.step(controller(fb))        # [mA] for the cycle just read
            truth = session.truth()                  # same cycle as fb
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from berthil.bus.factory import open_bus
from berthil.clock import ManualClock
from berthil.driver.client import DriveClient
from berthil.drives import DriveSet
from berthil.emulator.runner import EmulatedArm
from berthil.errors import ConfigError
from berthil.paths import resolve
from berthil.session.base import (
    EmulatorDeadError,
    SessionError,
    claim_virtual_channel,
    release_virtual_channel,
)

if TYPE_CHECKING:
    import can
    import numpy.typing as npt

    from berthil.config.schema import BerthilConfig
    from berthil.driver.health import HealthSnapshot
    from berthil.driver.receive import FrameTap
    from berthil.driver.types import FeedbackSet
    from berthil.emulator.truth import GroundTruth
    from berthil.emulator.world import World


class LockstepSession:
    """The emulated arm and its master in lock-step, in the caller's thread.

    Args:
        cfg: the whole config (``bus`` must be the ``virtual`` interface).
        channel: the virtual channel to use instead of ``bus.channel``.

    Raises:
        ConfigError: ``bus.interface`` is not ``virtual``, or the config is inconsistent
            (node ids, EDS, bus load: see :class:`DriveClient` and :class:`EmulatedArm`).
    """

    def __init__(self, cfg: BerthilConfig, *, channel: str | None = None) -> None:
        if cfg.bus.interface != "virtual":
            raise ConfigError(
                "config",
                "bus.interface",
                f"lock-step runs master and emulator in one process on a python-can virtual"
                f" channel; got {cfg.bus.interface!r} (use RealtimeSession for other buses)",
            )
        ch = channel if channel is not None else cfg.bus.channel
        if not ch:
            raise ConfigError("config", "bus.channel", "lock-step needs a virtual channel name")
        bus_cfg = dataclasses.replace(cfg.bus, channel=ch)
        self.cfg = dataclasses.replace(cfg, bus=bus_cfg)
        self.channel: str = ch
        """The python-can virtual channel both ends use."""
        self.period_s: float = 1.0 / bus_cfg.control_rate_hz
        """Control period [s]."""
        self.drives: DriveSet = DriveSet.load(resolve(cfg.drives.params_path))
        self._clock = ManualClock(0.0)
        self._closed = False
        self._started = False
        self._dead: EmulatorDeadError | None = None
        self._buses: list[can.BusABC] = []
        claim_virtual_channel(ch)
        try:
            master_bus = open_bus(bus_cfg, role="master")
            self._buses.append(master_bus)
            arm_bus = open_bus(bus_cfg, role="drive")
            self._buses.append(arm_bus)
            self.arm: EmulatedArm = EmulatedArm(self.cfg, mode="lockstep", bus=arm_bus)
            """The emulated drives: fault injection (``arm.faults``), drive status."""
            self.client: DriveClient = DriveClient(
                bus_cfg,
                cfg.driver,
                self.drives,
                clock=self._clock,
                bus=master_bus,
                idle=self._pump,
            )
            """The master (``sdo_read``, state, faults)."""
        except BaseException:
            for bus in self._buses:
                bus.shutdown()
            release_virtual_channel(ch)
            raise

    @classmethod
    def from_config(cls, cfg: BerthilConfig, *, channel: str | None = None) -> LockstepSession:
        """A session for ``cfg`` (see the class)."""
        return cls(cfg, channel=channel)

    # ------------------------------------------------------------------ the emulator

    @property
    def world(self) -> World:
        """The emulator's outside world: ``push``, ``hang_payload``, ``clamp``, ``release``."""
        return self.arm.simulation.world

    @property
    def time_s(self) -> float:
        """Simulated time [s]: the emulator's physics time."""
        return self.arm.simulation.time_s

    @property
    def clock(self) -> ManualClock:
        """The master's clock: simulated time, advanced one period per :meth:`step` (for
        time stamps of telemetry and logs on the same time base as the feedback)."""
        return self._clock

    @property
    def cycle(self) -> int:
        """Index of the last cycle (the last FeedbackSet's ``cycle``)."""
        return self.client.cycle

    def truth(self) -> GroundTruth:
        """The emulator's ground truth at the end of the last cycle (same cycle as the last
        FeedbackSet); for scoring and tests, never for control."""
        self._check_usable()
        return self.arm.truth_now()

    def _pump(self) -> int:
        """The client's idle hook: run the emulator on everything queued for it."""
        try:
            return self.arm.pump()
        except Exception as exc:
            dead = EmulatorDeadError(self.client.cycle, f"{type(exc).__name__}: {exc}")
            dead.__cause__ = exc
            self._dead = dead
            raise dead from exc

    # ------------------------------------------------------------------ the cycle

    def start(self) -> FeedbackSet:
        """Power the drives on, bring them up (NMT, SDO, start, enable).

        Returns:
            The first ENABLED cycle's feedback; its commands are the next :meth:`step`'s.

        Raises:
            EmulatorDeadError, and the bring-up errors of :meth:`DriveClient.bring_up`.
        """
        self._check_usable()
        if self._started:
            raise SessionError("start() was already called")
        self._started = True
        self.arm.open()
        return self.client.bring_up()

    def step(self, current_ma: npt.ArrayLike) -> FeedbackSet:
        """Send ``current_ma`` (shape (n,) [mA]) for the cycle just read, then run the next
        cycle: SYNC, the emulator steps one period and answers, its feedback.

        Raises:
            EmulatorDeadError: the emulator failed or was closed.
            CommandError: NaN, inf or the wrong shape (0 mA went out; no cycle was run).
        """
        if self._closed or self._dead is not None:
            self._check_usable()
        client = self.client
        client.send_commands(current_ma)
        self._clock.advance(self.period_s)
        client.sync()
        return client.collect()

    def stop(self) -> None:
        """0 mA with enable off for ``driver.stop_cycles`` cycles (state STOPPED)."""
        self._check_usable()
        self.client.stop()

    def reenable(self) -> FeedbackSet:
        """Clear latched faults and enable again (:meth:`DriveClient.reenable`)."""
        self._check_usable()
        return self.client.reenable()

    def sdo_read(self, node_id: int, index: int, subindex: int = 0) -> int:
        """Read an object of a drive by SDO between two cycles."""
        self._check_usable()
        return self.client.sdo_read(node_id, index, subindex)

    def health(self) -> HealthSnapshot:
        return self.client.health()

    def add_frame_tap(self, tap: FrameTap) -> None:
        """``tap(t_s, cob_id, data, is_rx)`` for every frame the master sends or receives;
        ``t_s`` is simulated time [s]."""
        self.client.add_frame_tap(tap)

    def close(self) -> None:
        """Stop the arm (if cycling), put the drives in pre-operational, release both
        ends of the bus; safe twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._dead is not None:
                self.client.idle = None  # stop cycles go out; nobody answers them
            self.client.shutdown()
        finally:
            try:
                self.arm.close()
            finally:
                for bus in self._buses:
                    bus.shutdown()
                release_virtual_channel(self.channel)

    def _check_usable(self) -> None:
        if self._closed:
            raise SessionError("the session is closed")
        if self._dead is not None:
            raise self._dead

    def __enter__(self) -> LockstepSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["LockstepSession"]
