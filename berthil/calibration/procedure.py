"""Running the arm for a calibration: held, moved slowly, settled, read — on any session.

:class:`HeldArm` wraps a started :class:`~berthil.session.Session` (lock-step, real
time, the robot) and the joint-space hold law (:mod:`berthil.control.hold`): every
control cycle it commands the hold law's currents for the current target, so the arm
is held the whole time, moves go along minimum-jerk profiles at a bounded speed, and
a reading is the average of a window of cycles taken once the arm is at rest::

    with HeldArm.start(session, model, cfg.calibration) as arm:   # session.start()
        arm.move_to(q_rad)            # minimum jerk, then settle (bounded time)
        q, counts = arm.measure()     # procedure.average_cycles cycles, all of them ok
    # leaving the block (normally, on an error or on Ctrl-C): hold stop_hold_s, then
    # session.stop() (0 mA, enable off)

Safety and validation, each a typed error (:mod:`berthil.calibration.errors`):

* every target must lie ``calibration.poses.margin_deg`` inside the joint limits
  (:class:`TargetOutsideLimitsError`), before the arm moves;
* a joint further than ``procedure.max_tracking_error_deg`` from its target stops the
  run (:class:`TrackingError`);
* the arm must come to rest within ``procedure.settle_timeout_s``
  (:class:`SettleTimeoutError`);
* feedback that is not ``ok``: a drive fault or a client that left ENABLED stops the run
  at once (:class:`ArmFaultError`); a reading window with a held (degraded) cycle is
  thrown away and taken again, at most ``procedure.max_retries`` times
  (:class:`DegradedFeedbackError`) — a reading never averages held values;
* a reading window in which the arm moved (a slip after settling) is taken again too
  (:class:`NotAtRestError` when it keeps moving);
* current saturation of the hold law is counted per joint (:attr:`HeldArm.stats`).

The weights of the bridge calibration are hung by a :class:`WeightOperator`: the
emulator's world (:class:`WorldOperator`, automatic) or a person guided step by step
(:class:`PromptOperator`, with a non-interactive mode for scripts). The arm keeps being
held while the operator works.

Time is counted in control cycles (``cycles × session.period_s``), so a run is the same
in lock-step and in real time, and exactly reproducible in lock-step.

Pure: numpy, the arm model and the hold law; the session is given (no python-can or
MuJoCo import here).
"""

from __future__ import annotations

import logging
import math
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TextIO

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import (
    ArmFaultError,
    CalibrationError,
    DegradedFeedbackError,
    NotAtRestError,
    SettleTimeoutError,
    TargetOutsideLimitsError,
    TrackingError,
)
from berthil.config.calibration_schema import CalibrationConfig, ProcedureConfig
from berthil.control.hold import HoldGains, JointHold, MinimumJerkMove
from berthil.model import ArmModel

if TYPE_CHECKING:
    from berthil.driver.types import FeedbackSet
    from berthil.session.base import Session

FloatArray = npt.NDArray[np.float64]
_log = logging.getLogger(__name__)

#: ``DriverState.ENABLED.value`` (compared by value: importing the driver pulls python-can).
_ENABLED = "enabled"


@dataclass(frozen=True, slots=True)
class ProcedureSettings:
    """How the arm is run (``calibration.procedure`` and ``calibration.poses.margin_deg``).

    Attributes:
        max_speed_rad_per_s: peak joint speed of the moves [rad/s].
        settle_speed_rad_per_s: at rest, every joint's mean speed over ``settle_cycles``
            cycles (angle range / duration) is at most this [rad/s].
        settle_cycles: the window of consecutive ok cycles that must be at rest.
        settle_timeout_s: longest wait for rest [s].
        average_cycles: cycles averaged per reading.
        max_retries: repeats of a reading whose window had feedback that was not ok.
        max_tracking_error_rad: largest allowed |q − q*| of any joint [rad].
        stop_hold_s: hold this long before disabling on the way out [s].
        operator_wait_s: non-interactive operator: time allowed per weight change [s].
        margin_rad: targets at least this far inside the joint limits [rad].
    """

    max_speed_rad_per_s: float
    settle_speed_rad_per_s: float
    settle_cycles: int
    settle_timeout_s: float
    average_cycles: int
    max_retries: int
    max_tracking_error_rad: float
    stop_hold_s: float
    operator_wait_s: float
    margin_rad: float

    @classmethod
    def from_config(cls, config: CalibrationConfig) -> ProcedureSettings:
        p: ProcedureConfig = config.procedure
        return cls(
            max_speed_rad_per_s=math.radians(p.max_speed_deg_per_s),
            settle_speed_rad_per_s=math.radians(p.settle_speed_deg_per_s),
            settle_cycles=p.settle_cycles,
            settle_timeout_s=p.settle_timeout_s,
            average_cycles=p.average_cycles,
            max_retries=p.max_retries,
            max_tracking_error_rad=math.radians(p.max_tracking_error_deg),
            stop_hold_s=p.stop_hold_s,
            operator_wait_s=p.operator_wait_s,
            margin_rad=math.radians(config.poses.margin_deg),
        )


@dataclass(slots=True)
class ArmStats:
    """What happened to the arm during a run (for the summary).

    Attributes:
        cycles: control cycles run.
        saturated_cycles: per joint, cycles in which the hold law's current was clipped
            at the drive's limit, shape (4,).
        degraded_cycles: cycles whose feedback was held for some drive.
        retries: readings taken again because their window was not all ok.
        max_tracking_error_rad: largest |q − q*| seen, per joint [rad], shape (4,).
    """

    cycles: int = 0
    saturated_cycles: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(4, dtype=np.int64)
    )
    degraded_cycles: int = 0
    retries: int = 0
    max_tracking_error_rad: FloatArray = field(default_factory=lambda: np.zeros(4))


@dataclass(frozen=True, slots=True)
class Progress:
    """One progress report of a procedure (for a progress bar or a log).

    Attributes:
        task: what is running (``"calibrate"``, ``"excite"``, ``"validate"``).
        completed: work done, in the task's units (readings, samples, poses).
        total: work planned, same units.
        description: one line for a person.
        detail: task-specific numbers (e.g. the RLS convergence), or empty.
    """

    task: str
    completed: float
    total: float
    description: str
    detail: dict[str, float] = field(default_factory=dict)


ProgressFn = Callable[[Progress], None]


class HeldArm:
    """The arm held by the hold law on a started session (module docstring).

    Use :meth:`start` (it starts the session) as a context manager; leaving it holds the
    arm ``stop_hold_s`` and then stops the session, also on an error or Ctrl-C.

    Args:
        session: a session whose :meth:`~berthil.session.Session.start` was called.
        first: the feedback ``start()`` returned.
        model: the arm model (G(q), J(q), limits).
        hold: the hold law.
        settings: how to run the arm.
        stop_requested: polled after every cycle; when it returns true the run raises
            ``KeyboardInterrupt`` there, between two cycles (the commands' Ctrl-C handler:
            an interrupt that lands inside the drive client's cycle would leave it
            half-way, and the arm could not be held on the way out).
    """

    def __init__(
        self,
        session: Session,
        first: FeedbackSet,
        model: ArmModel,
        hold: JointHold,
        settings: ProcedureSettings,
        *,
        stop_requested: Callable[[], bool] | None = None,
    ) -> None:
        self.session = session
        self.model = model
        self.hold = hold
        self.settings = settings
        self.stats = ArmStats()
        self.period_s = float(session.period_s)
        self._names = model.joint_names
        self._lo = model.lower_limits_rad
        self._hi = model.upper_limits_rad
        self._fb = first
        self._check_enabled(first, "at start")
        self._target = np.array(first.q_rad, dtype=np.float64)
        self._payload_kg = 0.0
        self._stopped = False
        self._stopping = False
        self._stop_requested = stop_requested

    @classmethod
    @contextmanager
    def start(
        cls,
        session: Session,
        model: ArmModel,
        config: CalibrationConfig,
        *,
        stop_requested: Callable[[], bool] | None = None,
    ) -> Iterator[HeldArm]:
        """Start ``session`` and hold the arm where it is; on leaving, :meth:`stop`."""
        hold = JointHold(model, session.drives, HoldGains.from_config(config.hold))
        settings = ProcedureSettings.from_config(config)
        first = session.start()
        arm = cls(session, first, model, hold, settings, stop_requested=stop_requested)
        try:
            yield arm
        except BaseException as exc:
            arm.stop(leaving=exc)
            raise
        arm.stop()

    # ------------------------------------------------------------------ state

    @property
    def feedback(self) -> FeedbackSet:
        """The last cycle's feedback."""
        return self._fb

    @property
    def target_rad(self) -> FloatArray:
        """Where the arm is held [rad], shape (4,) (a copy)."""
        return np.array(self._target, dtype=np.float64)

    @property
    def payload_kg(self) -> float:
        """The mass the hold law feeds forward at the hand [kg]."""
        return self._payload_kg

    @payload_kg.setter
    def payload_kg(self, mass_kg: float) -> None:
        if not (math.isfinite(mass_kg) and mass_kg >= 0.0):
            raise CalibrationError(f"payload mass must be >= 0 kg, got {mass_kg!r}")
        self._payload_kg = float(mass_kg)

    @property
    def time_s(self) -> float:
        """Time since the hold began, counted in control cycles [s]."""
        return self.stats.cycles * self.period_s

    # ------------------------------------------------------------------ the cycle

    def cycle(self, v_target_rad_per_s: FloatArray | None = None) -> FeedbackSet:
        """One control cycle: the hold law's currents for the target (and its velocity when
        moving), the next feedback.

        Raises:
            ArmFaultError: the client left ENABLED (drive fault, bus error, stop).
            TrackingError: a joint is further than the limit from its target.
            KeyboardInterrupt: ``stop_requested()`` became true.
        """
        fb = self._fb
        cmd = self.hold.command(
            fb.q_rad,
            fb.v_rad_s,
            self._target,
            v_target_rad_per_s=v_target_rad_per_s,
            payload_mass_kg=self._payload_kg,
        )
        stats = self.stats
        stats.saturated_cycles += cmd.saturated
        fb = self.session.step(cmd.current_ma)
        self._fb = fb
        stats.cycles += 1
        self._check_enabled(fb, "while holding")
        if fb.degraded:
            stats.degraded_cycles += 1
        else:
            err = np.abs(np.asarray(fb.q_rad) - self._target)
            np.maximum(stats.max_tracking_error_rad, err, out=stats.max_tracking_error_rad)
            worst = int(np.argmax(err))
            if err[worst] > self.settings.max_tracking_error_rad:
                raise TrackingError(
                    f"{math.degrees(err[worst]):.1f}° from its target (limit "
                    f"{math.degrees(self.settings.max_tracking_error_rad):.1f}°) at cycle "
                    f"{fb.cycle}: blocked, overloaded or a wrong model",
                    joint=self._names[worst],
                )
        if self._stop_requested is not None and not self._stopping and self._stop_requested():
            raise KeyboardInterrupt
        return fb

    def _check_enabled(self, fb: FeedbackSet, when: str) -> None:
        if fb.state.value != _ENABLED:
            raise ArmFaultError(
                f"feedback of cycle {fb.cycle} {when}: the drives are {fb.state.value}"
                + (f" ({'; '.join(str(f) for f in fb.faults)})" if fb.faults else ""),
                cycle=fb.cycle,
                faults=tuple(str(f) for f in fb.faults),
            )

    def hold_for(self, duration_s: float) -> None:
        """Hold the target for ``duration_s`` (whole cycles, at least one)."""
        for _ in range(max(1, math.ceil(duration_s / self.period_s - 1e-9))):
            self.cycle()

    def hold_until(self, done: Callable[[float], bool]) -> float:
        """Hold the target until ``done(elapsed_s)`` is true; returns the time it took [s]."""
        t0 = self.time_s
        while not done(self.time_s - t0):
            self.cycle()
        return self.time_s - t0

    # ------------------------------------------------------------------ moves

    def check_target(self, q_rad: npt.ArrayLike) -> FloatArray:
        """``q_rad`` as a (4,) array if it is ``margin_rad`` inside every joint limit.

        Raises:
            TargetOutsideLimitsError: naming the joint.
        """
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != self._target.shape or not np.all(np.isfinite(q)):
            raise CalibrationError(f"target must be {self._target.shape[0]} finite angles, got {q}")
        m = self.settings.margin_rad
        for i, name in enumerate(self._names):
            lo, hi = self._lo[i] + m, self._hi[i] - m
            if not lo - 1e-9 <= q[i] <= hi + 1e-9:
                raise TargetOutsideLimitsError(
                    f"target {math.degrees(q[i]):.2f}° is not within [{math.degrees(lo):.2f}°, "
                    f"{math.degrees(hi):.2f}°] ({math.degrees(m):.1f}° inside the limits)",
                    joint=name,
                )
        return q

    def move_to(
        self,
        q_rad: npt.ArrayLike,
        *,
        max_speed_rad_per_s: float | None = None,
        settle: bool = True,
    ) -> FeedbackSet:
        """Move to ``q_rad`` along a minimum-jerk profile, then (by default) settle.

        Args:
            q_rad: the target [rad], shape (4,), ``margin_rad`` inside the limits.
            max_speed_rad_per_s: peak joint speed (default ``settings.max_speed_rad_per_s``).
            settle: wait for rest at the end (:meth:`settle`).
        """
        q_end = self.check_target(q_rad)
        speed = max_speed_rad_per_s or self.settings.max_speed_rad_per_s
        move = MinimumJerkMove(self._target, q_end, speed, start_time_s=self.time_s)
        while self.time_s < move.end_time_s:
            # the command of this cycle acts during the next period: aim at its end
            self._target, v_ref = move.sample(self.time_s + self.period_s)
            self.cycle(v_ref)
        self._target = q_end.copy()
        return self.settle() if settle else self._fb

    def settle(self) -> FeedbackSet:
        """Hold until the arm is at rest: over the last ``settle_cycles`` consecutive ok
        cycles every joint moved by at most ``settle_speed_rad_per_s`` × their duration
        (max − min of its angle; the drives' velocity, quantised at one encoder count per
        period, cannot see the slow end of a settling oscillation).

        Raises:
            SettleTimeoutError: not at rest within ``settle_timeout_s`` (names the joint).
        """
        s = self.settings
        n = s.settle_cycles
        tol = s.settle_speed_rad_per_s * n * self.period_s
        window: deque[FloatArray] = deque(maxlen=n)
        t_end = self.time_s + s.settle_timeout_s
        spread = np.zeros(4)
        while True:
            if len(window) == n:
                a = np.array(window)
                spread = a.max(axis=0) - a.min(axis=0)
                if float(np.max(spread)) <= tol:
                    return self._fb
            if self.time_s >= t_end:
                worst = int(np.argmax(spread))
                raise SettleTimeoutError(
                    f"not at rest after {s.settle_timeout_s:g} s: it moved"
                    f" {math.degrees(spread[worst]):.4f}° over the last {n} cycles (at rest:"
                    f" <= {math.degrees(tol):.4f}°, i.e."
                    f" {math.degrees(s.settle_speed_rad_per_s):g}°/s)",
                    joint=self._names[worst],
                )
            fb = self.cycle()
            if fb.ok:
                window.append(np.array(fb.q_rad, dtype=np.float64))
            else:
                window.clear()

    # ------------------------------------------------------------------ readings

    def measure(self, n_cycles: int | None = None) -> tuple[FloatArray, FloatArray]:
        """Hold and record ``n_cycles`` (default ``average_cycles``) consecutive ok cycles
        at rest.

        A window is discarded, the arm settles again and the window is repeated (at most
        ``max_retries`` times) when a cycle in it is not ok (a drive's feedback held), or
        when the arm moved during it: some joint's angle range over the window above
        ``settle_speed_rad_per_s`` × its duration (a slip after settling; the gauges
        would read inertial torque). A reading never averages held values or motion.

        Returns:
            ``(q_rad, bridge_counts)``, shapes (n, 4) each [rad], [counts].

        Raises:
            DegradedFeedbackError: every attempt had a cycle that was not ok.
            NotAtRestError: the last attempt moved (the others moved or were not ok).
        """
        n = n_cycles or self.settings.average_cycles
        tol = self.settings.settle_speed_rad_per_s * n * self.period_s
        problem = ""
        moved: FloatArray | None = None
        for attempt in range(self.settings.max_retries + 1):
            if attempt:
                self.stats.retries += 1
                self.settle()
            q = np.empty((n, 4))
            c = np.empty((n, 4))
            for k in range(n):
                fb = self.cycle()
                if not fb.ok:
                    held = [self._names[i] for i in np.flatnonzero(~np.asarray(fb.fresh))]
                    problem = f"held feedback ({', '.join(held) or 'not enabled'})"
                    moved = None
                    break
                q[k] = fb.q_rad
                c[k] = fb.bridge_counts
            else:
                spread = q.max(axis=0) - q.min(axis=0)
                if float(np.max(spread)) <= tol:
                    return q, c
                moved = spread
                problem = "motion"
        attempts = self.settings.max_retries + 1
        if moved is not None:
            worst = int(np.argmax(moved))
            raise NotAtRestError(
                f"moved {math.degrees(moved[worst]):.4f}° during a reading window of {n} cycles"
                f" (at rest: <= {math.degrees(tol):.4f}°), in each of {attempts} attempt(s)"
                " that were not spoiled otherwise: it does not stay at rest (slipping,"
                " oscillating, or a load it cannot hold)",
                joint=self._names[worst],
            )
        raise DegradedFeedbackError(
            f"{attempts} reading window(s) of {n} cycles each failed (last: {problem});"
            " no reading is made from held values",
            attempts=attempts,
        )

    # ------------------------------------------------------------------ the way out

    def stop(self, *, leaving: BaseException | None = None) -> None:
        """Hold ``stop_hold_s`` (if the drives are still enabled), then ``session.stop()``
        (0 mA, enable off). Safe twice.

        Args:
            leaving: the exception the run is leaving with, if any (an error, Ctrl-C). A
                failure while holding or stopping is then logged (warning, with its
                traceback) instead of replacing it; without one it is raised (after the
                stop went out).
        """
        if self._stopped:
            return
        self._stopped = True
        self._stopping = True
        try:
            if self._fb.state.value == _ENABLED and self.settings.stop_hold_s > 0.0:
                self.hold_for(self.settings.stop_hold_s)
        except Exception as exc:
            if leaving is None:
                raise
            _log.warning(
                "while holding the arm on the way out (leaving with %r): %s",
                leaving,
                exc,
                exc_info=True,
            )
        finally:
            try:
                self.session.stop()
            except Exception as exc:
                if leaving is None:
                    raise
                _log.warning(
                    "while stopping the drives on the way out (leaving with %r): %s",
                    leaving,
                    exc,
                    exc_info=True,
                )


# --------------------------------------------------------------------------- operators


@dataclass(frozen=True, slots=True)
class WeightChange:
    """What the operator is asked to do: take ``from_kg`` off the hand and hang ``to_kg``.

    Attributes:
        from_kg: the mass at the hand now [kg] (0: none).
        to_kg: the mass to hang instead [kg] (0: take it off only).
        pose_index: the pose (0-based).
        n_poses: how many poses the run has.
    """

    from_kg: float
    to_kg: float
    pose_index: int
    n_poses: int

    @property
    def instruction(self) -> str:
        """One line for a person."""
        where = f"pose {self.pose_index + 1}/{self.n_poses}"
        if self.from_kg == 0.0:
            return f"{where}: hang {self.to_kg:g} kg at the hand"
        if self.to_kg == 0.0:
            return f"{where}: take the {self.from_kg:g} kg weight off the hand"
        return f"{where}: take the {self.from_kg:g} kg weight off, hang {self.to_kg:g} kg"


class WeightOperator(Protocol):
    """Who hangs the weights. The arm is held (cycles keep running) while it works:
    :meth:`begin` must not block; :meth:`done` is polled once per control cycle."""

    def begin(self, change: WeightChange) -> None:
        """Ask for the change."""
        ...

    def done(self, elapsed_s: float) -> bool:
        """True once the change is made (``elapsed_s`` since :meth:`begin`, in cycles)."""
        ...

    def close(self) -> float | None:
        """Release what the operator holds (input thread, world events); returns the mass
        still at the hand [kg] if it is known (None: ask the person)."""
        ...


class WorldOperator:
    """The emulator's world hangs the weights, at once (``World.hang_payload`` /
    ``World.release``).

    Args:
        world_access: a context manager giving the world (``nullcontext(session.world)``
            in lock-step; the emulator's lock in real time with an emulator thread).
    """

    def __init__(self, world_access: Callable[[], AbstractContextManager[Any]]) -> None:
        self._access = world_access
        self._event: Any = None

    @classmethod
    def of_world(cls, world: Any) -> WorldOperator:
        """For a world used from the caller's thread only (lock-step)."""
        return cls(lambda: nullcontext(world))

    def begin(self, change: WeightChange) -> None:
        with self._access() as world:
            if self._event is not None:
                world.release(self._event)
                self._event = None
            if change.to_kg > 0.0:
                self._event = world.hang_payload(change.to_kg)

    def done(self, elapsed_s: float) -> bool:
        return True

    def close(self) -> float | None:
        if self._event is not None:
            with self._access() as world:
                world.release(self._event)
            self._event = None
        return 0.0


class PromptOperator:
    """A person hangs the weights, guided one step at a time on a terminal.

    Interactive: prints the instruction and ``press Enter when done``; a thread reads the
    line (the arm stays held meanwhile). Non-interactive (``assume_done=True``, the
    commands' ``--yes``): prints the instruction and assumes it is done after
    ``wait_s``.

    Args:
        wait_s: non-interactive: time allowed per change [s].
        assume_done: do not read the terminal.
        out: where instructions go (default stdout).
        read_line: reads one line, blocking (default ``sys.stdin.readline``).
    """

    def __init__(
        self,
        *,
        wait_s: float,
        assume_done: bool,
        out: TextIO | None = None,
        read_line: Callable[[], str] | None = None,
    ) -> None:
        self.wait_s = float(wait_s)
        self.assume_done = assume_done
        self._out = out
        self._read_line = read_line or sys.stdin.readline
        self._entered = threading.Event()

    def _say(self, text: str) -> None:
        out = self._out or sys.stdout
        out.write(text + "\n")
        out.flush()

    def begin(self, change: WeightChange) -> None:
        self._entered.clear()
        if self.assume_done:
            self._say(f"{change.instruction} (assumed done in {self.wait_s:g} s)")
            return
        self._say(f"{change.instruction}, then press Enter (the arm is held)")
        threading.Thread(target=self._wait_for_enter, name="berthil-operator", daemon=True).start()

    def _wait_for_enter(self) -> None:
        self._read_line()
        self._entered.set()

    def done(self, elapsed_s: float) -> bool:
        if self.assume_done:
            return elapsed_s >= self.wait_s
        return self._entered.is_set()

    def close(self) -> float | None:
        self._entered.set()
        return None
