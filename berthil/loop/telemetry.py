"""The loop's cycles and states on the telemetry channel and in the session log.

:class:`TelemetryObserver` maps each cycle of a :class:`~berthil.loop.controller.ControllerLoop`
onto :class:`~berthil.telemetry.facade.Telemetry`:

* ``…/control`` every cycle, the values taken from the loop's own objects (nothing is
  recomputed): X, X_d, c, DZ and the estimates f̂, Â, B̂, K̂ from the
  :class:`~berthil.control.law.ComplianceController`, X_r from the loop, F_ext and the
  measured and gravity torques from the :class:`~berthil.loop.estimate.StateEstimator`,
  the commanded currents the loop is about to send, q, q̇, applied currents and the
  current-limit bits from the cycle's feedback, the cycle's lateness from a real-time
  session's deadline monitor (0 in lock-step). Sign of ``f_ext_n``: the paper's F_ext
  = −(force the environment applies to the hand), as the law uses it and as the truth
  channel's ``external_force_n``. While the loop is ``stopping`` (the joint hold) the
  law does not run: its fields keep the last running cycle's values;
* ``…/drives`` and (emulator) ``…/truth`` at their configured rates;
* ``…/events``: every state change (``state``, with the stop reason), each stop decision
  (``stop``: cause and message, at the cycle that decided it; again if a controlled stop
  escalates), an immediate stop also as a ``fault`` (drive fault, feedback lost, bus
  error: the message names the drive), and the emulator world's scripted events as
  experiment phases (``phase``: ``force_step#1 start``, ``clamp#3 end``, ...).

The cycle itself only keeps references (one tuple: the feedback, the loop's state and
the lists of the law, the estimator and the loop, which are new objects every cycle and
never changed afterwards; the feedback is immutable): the values are read, the norms
computed and the records packed later, several cycles at once, in a cycle that does heavy
work anyway (a drives or truth sample, the 20 ms write:
:meth:`~berthil.telemetry.facade.Telemetry.publish_control_later`). A cycle thus spends
~1 µs here instead of the ~4 µs (warm) to ~18 µs (between real cycles, with cold
caches) of gathering and packing its own record. ``tests/test_loop_telemetry.py``
checks every logged value against a copy taken in the cycle (the guard against an
object changed in place).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from berthil.driver.types import FeedbackSet
from berthil.emulator.truth import GroundTruth
from berthil.emulator.world import World, WorldEvent
from berthil.loop.controller import ControllerLoop, LoopState
from berthil.loop.safety import StopCategory, StopReason
from berthil.session.deadline import DeadlineMonitor
from berthil.telemetry.facade import Telemetry

PHASE_RECHECK_S = 0.1
"""The world's events are looked at again at least this often (events added while the
run goes on) [s]; otherwise only at the next scheduled start or end."""


def describe_world_event(event: WorldEvent) -> str:
    """One line about a world event, e.g. ``step force [0.0, -0.6, 0.0] N on the hand``."""
    peak = getattr(event, "peak_force_n", None)
    window = f"from {event.start_s:g} s" + (
        f" to {event.end_s:g} s" if math.isfinite(event.end_s) else ""
    )
    if peak is not None:
        force = [round(float(f), 6) for f in peak]
        return f"{getattr(event, 'profile', 'step')} force {force} N on the hand, {window}"
    return f"{event.kind}, {window}"


class WorldPhases:
    """Experiment phases from the emulator world: a ``phase`` event when a scripted world
    event (push, payload, clamp, obstacle) starts or ends.

    O(1) per cycle: the world is looked at only when the next scheduled start or end is
    due, or every :data:`PHASE_RECHECK_S`.
    """

    def __init__(self, world: World) -> None:
        self.world = world
        self._active: dict[str, WorldEvent] = {}
        self._next_s = -math.inf

    def poll(self, telemetry: Telemetry, cycle: int, t_s: float) -> None:
        """Publish the phases that began or ended since the last call."""
        world = self.world
        now = world.now_s
        if now < self._next_s:
            return
        active = {ev.label: ev for ev in world.events if ev.is_active(now)}
        for label, ev in self._active.items():
            if label not in active:
                telemetry.event("phase", f"{label} end", describe_world_event(ev), t_s=t_s,
                                cycle=cycle)  # fmt: skip
        for label, ev in active.items():
            if label not in self._active:
                telemetry.event("phase", f"{label} start", describe_world_event(ev), t_s=t_s,
                                cycle=cycle)  # fmt: skip
        self._active = active
        upcoming = [s for ev in world.events for s in (ev.start_s, ev.end_s) if s > now]
        self._next_s = min([now + PHASE_RECHECK_S, *upcoming])


class TelemetryObserver:
    """Publishes and logs the loop (a :class:`~berthil.loop.controller.LoopObserver`).

    Build it with :meth:`for_session` (which finds the truth, the deadline monitor and the
    world a session has).

    Args:
        telemetry: the run's telemetry (publisher and recorder).
        current_limit_ma: each drive's limit [mA] (part of every control sample).
        truth: the emulator's ground truth of the last cycle (``LockstepSession.truth``),
            or None.
        deadline: a real-time session's deadline monitor (``lateness_s``), or None.
        world: the emulator's world (experiment phases), or None.
    """

    def __init__(
        self,
        telemetry: Telemetry,
        current_limit_ma: Sequence[float],
        truth: Callable[[], GroundTruth] | None = None,
        deadline: DeadlineMonitor | None = None,
        world: World | None = None,
    ) -> None:
        self.telemetry = telemetry
        self._limit = [float(x) for x in current_limit_ma]
        self._truth = truth
        self._deadline = deadline
        self._phases = WorldPhases(world) if world is not None else None
        self._drives_every = telemetry.drives_every_n_cycles
        self._truth_every = telemetry.truth_every_n_cycles
        self._stop_told: StopReason | None = None
        self._cycle: int | None = None
        telemetry.set_control_source(self._control_fields)
        self._later = telemetry.publish_control_later

    @classmethod
    def for_session(cls, telemetry: Telemetry, session: Any) -> TelemetryObserver:
        """The observer for ``session``: truth only where it is the same cycle's
        (lock-step), the deadline monitor of a real-time session, the world of an
        emulator in this process. With ``telemetry.when_full: auto`` a session without a
        deadline monitor (lock-step) waits for the telemetry process when the queue is
        full rather than drop records (:attr:`Telemetry.wait_when_full`)."""
        truth = getattr(session, "truth", None)
        deadline = getattr(session, "deadline", None)
        if telemetry.when_full == "auto":
            telemetry.wait_when_full = not isinstance(deadline, DeadlineMonitor)
        world = getattr(session, "world", None)
        arm = getattr(session, "arm", None)
        if world is None and arm is not None:
            world = arm.simulation.world
        return cls(
            telemetry,
            session.drives.current_limit_ma.tolist(),
            truth=truth if callable(truth) else None,
            deadline=deadline if isinstance(deadline, DeadlineMonitor) else None,
            world=world,
        )

    def on_cycle(self, loop: ControllerLoop, fb: FeedbackSet, current_ma: Sequence[float]) -> None:
        tel = self.telemetry
        self._cycle = cycle = fb.cycle
        if not cycle % self._drives_every:
            tel.publish_drives(fb, loop.session.health)
        if self._truth is not None and not cycle % self._truth_every:
            tel.publish_truth(cycle, fb.t_s, self._truth)
        if self._phases is not None:
            self._phases.poll(tel, cycle, fb.t_s)
        ctl, est, deadline = loop.controller, loop.estimator, self._deadline
        self._later(
            (fb, loop.state, ctl.x_m, loop.x_r_m, ctl.x_d_m, est.f_ext_n,
             est.torque_measured_n_m, est.torque_gravity_n_m, current_ma, ctl.c, ctl.dz_n,
             ctl.f_hat, ctl.a_hat, ctl.b_hat, ctl.k_hat,
             0.0 if deadline is None else deadline.last_lateness_s)
        )  # fmt: skip

    def _control_fields(self, capture: tuple[Any, ...]) -> tuple[Any, ...]:
        """The ``…/control`` values of one cycle's capture (when the telemetry packs its
        captures, several cycles at once: the norms and the feedback's arrays are made
        here, not in the cycle)."""
        (fb, state, x, x_r, x_d, f_ext, tau_m, tau_g, current, c, dz, f, a, b, k,
         late) = capture  # fmt: skip
        hypot = math.hypot
        return (
            fb.cycle, fb.t_s, state.value, fb.q_rad, fb.v_rad_s, x, x_r, x_d, f_ext, tau_m,
            tau_g, current, fb.applied_current_ma, self._limit, fb.current_limit_active, c,
            dz, hypot(*f), hypot(*a[0], *a[1], *a[2]), hypot(*b[0], *b[1], *b[2]),
            hypot(*k[0], *k[1], *k[2]), late,
        )  # fmt: skip

    def on_state(self, loop: ControllerLoop, state: LoopState, reason: StopReason | None) -> None:
        tel = self.telemetry
        if reason is not None and reason is not self._stop_told:  # a stop (or an escalation)
            self._stop_told = reason
            tel.event("stop", reason.cause.value, reason.message, t_s=reason.t_s,
                      cycle=reason.cycle)  # fmt: skip
            if reason.category is StopCategory.IMMEDIATE:
                tel.event("fault", reason.cause.value, reason.message, t_s=reason.t_s,
                          cycle=reason.cycle)  # fmt: skip
        tel.event("state", state.value, "" if reason is None else str(reason), cycle=self._cycle)
