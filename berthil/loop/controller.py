"""The controller process: the adaptive compliance law run on a session, cycle by cycle.

One cycle, the same in lock-step and in real time (it only sees a
:class:`~berthil.session.base.Session`)::

    fb = session.step(current_ma)          # the commands of the last cycle, this feedback
    safety.check_feedback(fb)              # fault, feedback lost, bus error -> immediate stop
    estimator.update(fb)                   # q, q̇, calibrated torques, filtered F_ext
    safety.check_state(fb, F_ext)          # joint limits, non-finite values, |F_ext|
    X_r, Ẋ_r, Ẍ_r = trajectory.sample(t)
    current_ma = controller.step(...)      # eqs. (3)-(18)
    safety.check_control(fb, controller)   # Cartesian speed, estimate bounds
    observers                              # telemetry, log, status, summary

States (:class:`LoopState`): ``idle`` → ``enabling`` (bring-up, first ENABLED cycle) →
``running`` → ``stopping`` (controlled stop: the joint hold keeps the pose for
``controller.safety.stop_hold_s``, then the drives are disabled and the brakes engage) →
``idle``; an immediate stop (0 mA with enable off at once) ends in ``fault``. See
:mod:`berthil.loop.safety` for the causes. :meth:`ControllerLoop.request_stop` (a
signal handler may call it) asks for a controlled stop at the next cycle.

The loop never reads ground truth; observers may (tests, telemetry of the emulator).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from berthil.calibration.external import ExternalForceEstimator
from berthil.config.schema import BerthilConfig
from berthil.control.hold import HoldGains, JointHold
from berthil.control.law import ComplianceController, NonFiniteControlError
from berthil.control.path import check_path
from berthil.control.posture import PostureParams
from berthil.control.trajectory import Trajectory, trajectory_from_config
from berthil.driver.types import FeedbackSet
from berthil.errors import BerthilError
from berthil.loop.estimate import StateEstimator
from berthil.loop.safety import SafetyMonitor, StopCategory, StopCause, StopReason, finite_currents
from berthil.model import ArmModel, SingularConfigurationError
from berthil.session.base import Session

FloatArray = npt.NDArray[np.float64]

START_POSE_TOLERANCE_DEG = 3.0
"""How far (any joint) the actual start pose may be from the one the path was checked
from [deg]."""


class LoopState(enum.Enum):
    """The controller process's named states."""

    IDLE = "idle"
    ENABLING = "enabling"
    RUNNING = "running"
    STOPPING = "stopping"
    FAULT = "fault"


class LoopObserver(Protocol):
    """Something that watches the loop (telemetry, log, live status, summary, tests)."""

    def on_cycle(self, loop: ControllerLoop, fb: FeedbackSet, current_ma: Sequence[float]) -> None:
        """Once per cycle, after the commands for ``fb`` are decided, before they are sent."""
        ...

    def on_state(self, loop: ControllerLoop, state: LoopState, reason: StopReason | None) -> None:
        """At every state change (``reason``: the stop that caused it, if any)."""
        ...


@dataclass(frozen=True, slots=True)
class RunResult:
    """How a run ended.

    Attributes:
        state: the final state (``idle`` after a controlled stop, ``fault`` after an
            immediate one).
        stop_reason: why it stopped.
        cycles: control cycles run (the stop's cycles included).
        run_time_s: session time from the first ENABLED cycle to the stop decision [s].
        stop_errors: errors raised while stopping (the stop went on regardless).
    """

    state: LoopState
    stop_reason: StopReason
    cycles: int
    run_time_s: float
    stop_errors: tuple[str, ...]


class ControllerLoop:
    """The controller process on one session (see the module docstring).

    Args:
        session: the arm (lock-step, real time or the robot).
        model: the controller's arm model.
        cfg: the whole config (``controller``, ``calibration.hold``).
        force: the calibrated external-force estimator (from the result files).
        observers: watchers of every cycle and state change.
        trajectory: X_r(t); default ``controller.trajectory`` from the start position.
    """

    def __init__(
        self,
        session: Session,
        model: ArmModel,
        cfg: BerthilConfig,
        force: ExternalForceEstimator,
        *,
        observers: Sequence[LoopObserver] = (),
        trajectory: Trajectory | None = None,
    ) -> None:
        self.session = session
        self.model = model
        self.cfg = cfg
        period = session.period_s
        c = cfg.controller
        self.controller = ComplianceController(model, session.drives, c, period)
        self.estimator = StateEstimator(
            force,
            model,
            c.estimate.f_ext_cutoff_hz,
            period,
            compensate_link_dynamics=c.estimate.compensate_link_dynamics,
            acceleration_cutoff_hz=c.estimate.acceleration_cutoff_hz,
        )
        self.safety = SafetyMonitor(
            c.safety,
            model.lower_limits_rad.tolist(),
            model.upper_limits_rad.tolist(),
            model.joint_names,
        )
        self.hold = JointHold(model, session.drives, HoldGains.from_config(cfg.calibration.hold))
        self.observers: list[LoopObserver] = list(observers)
        self._trajectory_given = trajectory
        self.trajectory: Trajectory | None = trajectory
        self.state = LoopState.IDLE
        self.stop_reason: StopReason | None = None
        self.t_run_s = 0.0
        """Time since the first ENABLED cycle [s] (the trajectory's time)."""
        self.x_r_m: list[float] = [0.0, 0.0, 0.0]
        """X_r of the current cycle [m] (during a stop: the last one)."""
        self.hold_target_rad: FloatArray | None = None
        """The pose a controlled stop holds [rad]."""
        self.cycles = 0
        self._requested: str | None = None
        self._stop_errors: list[str] = []

    # ------------------------------------------------------------------ control

    def request_stop(self, message: str = "operator request") -> None:
        """Ask for a controlled stop at the next cycle (safe from a signal handler)."""
        self._requested = message

    def run(self, duration_s: float) -> RunResult:
        """Check the path, bring the arm up, run the law for ``duration_s`` [s], stop.

        The reference path (``controller.trajectory``) is checked before anything is
        enabled, from the emulator's start pose (``emulator.initial_position_deg``); if the
        arm turns out to start elsewhere (by more than
        :data:`START_POSE_TOLERANCE_DEG` in a joint), the run stops at once (controlled).
        Never raises for anything the arm or the law does once enabled: that is the
        result's stop reason.

        Raises:
            PathCheckError: the path leaves the joint-limit margin (nothing enabled).
            BerthilError: bring-up failed (nothing was enabled).
        """
        if not duration_s > 0.0:
            raise ValueError(f"duration_s must be > 0, got {duration_s}")
        checked_start = None
        if self._trajectory_given is None:
            checked_start = np.deg2rad(
                np.array(self.cfg.emulator.initial_position_deg, dtype=np.float64)
            )
            x_check = self.model.position_ee_in_base(checked_start).tolist()
            self._check_path(
                trajectory_from_config(self.cfg.controller.trajectory, x_check), checked_start
            )
        self._set_state(LoopState.ENABLING, None)
        try:
            fb = self.session.start()
        except BerthilError:
            self._set_state(LoopState.FAULT, None)
            raise
        t0 = fb.t_s
        q0 = fb.q_rad
        self.controller.reset(q0)
        self.estimator.reset()
        self.safety.reset()
        x0 = self.model.position_ee_in_base(q0).tolist()
        self.x_r_m = x0
        reason = None
        traj = self._trajectory_given
        if traj is None:
            traj = trajectory_from_config(self.cfg.controller.trajectory, x0)
            if checked_start is not None:
                off = np.degrees(np.max(np.abs(q0 - checked_start)))
                if off > START_POSE_TOLERANCE_DEG:
                    reason = StopReason(
                        StopCause.PATH_REFUSED,
                        fb.cycle,
                        fb.t_s,
                        f"the arm starts {off:.1f}° away from the pose its path was checked"
                        f" from (emulator.initial_position_deg); set it to the actual pose",
                    )
        self.trajectory = traj
        self._set_state(LoopState.RUNNING, None)
        safety, estimator, ctl, session = self.safety, self.estimator, self.controller, self.session
        observers = self.observers
        use_f_ext = self.cfg.controller.estimate.f_ext_enabled
        zero = [0.0, 0.0, 0.0]
        while reason is None:
            t = fb.t_s - t0
            self.t_run_s = t
            reason = safety.check_feedback(fb)
            if reason is not None:
                break
            q, v = fb.q_rad, fb.v_rad_s
            estimator.update(fb, ctl.observe(q))
            reason = safety.check_state(fb, estimator.f_ext_n)
            if reason is not None:
                break
            if self._requested is not None:
                reason = StopReason(StopCause.OPERATOR, fb.cycle, fb.t_s, self._requested)
                break
            if t >= duration_s:
                reason = StopReason(
                    StopCause.FINISHED, fb.cycle, fb.t_s, f"ran {duration_s:g} s as asked"
                )
                break
            x_r, xd_r, xdd_r = traj.sample(t)
            self.x_r_m = x_r
            f_ext = estimator.f_ext_n if use_f_ext else zero
            try:
                current = ctl.step(q, v, x_r, xd_r, xdd_r, f_ext)
            except (SingularConfigurationError, NonFiniteControlError) as exc:
                reason = StopReason(StopCause.CONTROL_LAW, fb.cycle, fb.t_s, str(exc))
                break
            reason = safety.check_control(fb, ctl)
            if reason is not None:
                break
            for obs in observers:
                obs.on_cycle(self, fb, current)
            try:
                fb = session.step(current)
            except BerthilError as exc:
                reason = StopReason(StopCause.SESSION, fb.cycle, fb.t_s, str(exc))
                break
            self.cycles += 1
        return self._stop(reason, fb)

    # ------------------------------------------------------------------ internals

    def _check_path(self, traj: Trajectory, q_start_rad: FloatArray) -> None:
        """The reference path from ``q_start_rad`` against the joint-limit margin.

        Raises:
            PathCheckError: naming the joint and the time.
        """
        c = self.cfg.controller
        posture = PostureParams.from_config(
            c.posture, self.model.lower_limits_rad, self.model.upper_limits_rad
        )
        check_path(
            self.model,
            traj,
            q_start_rad,
            posture,
            math.radians(c.trajectory.path_margin_deg),
            c.trajectory.path_check_step_s,
        )

    def _set_state(self, state: LoopState, reason: StopReason | None) -> None:
        self.state = state
        for obs in self.observers:
            obs.on_state(self, state, reason)

    def _stop(self, reason: StopReason, fb: FeedbackSet) -> RunResult:
        self.stop_reason = reason
        run_time = self.t_run_s
        q = fb.q_rad
        if reason.category is StopCategory.CONTROLLED and bool(np.all(np.isfinite(q))):
            self._set_state(LoopState.STOPPING, reason)
            escalated = self._hold_then_disable(fb)
            if escalated is None:
                self._set_state(LoopState.IDLE, reason)
                return self._result(LoopState.IDLE, reason, run_time)
            reason = escalated
            self.stop_reason = reason
        self._immediate()
        self._set_state(LoopState.FAULT, reason)
        return self._result(LoopState.FAULT, reason, run_time)

    def _hold_then_disable(self, fb: FeedbackSet) -> StopReason | None:
        """Hold the pose of ``fb`` for ``stop_hold_s``, then disable; a fault on the way
        is returned (the caller stops at once)."""
        session, hold = self.session, self.hold
        target = np.array(fb.q_rad)
        self.hold_target_rad = target
        n = round(self.cfg.controller.safety.stop_hold_s / session.period_s)
        for _ in range(n):
            current = hold.command(fb.q_rad, fb.v_rad_s, target).current_ma.tolist()
            if not finite_currents(current):
                return StopReason(
                    StopCause.ESTIMATE, fb.cycle, fb.t_s, f"hold produced {current} mA"
                )
            for obs in self.observers:
                obs.on_cycle(self, fb, current)
            try:
                fb = session.step(current)
            except BerthilError as exc:
                return StopReason(StopCause.SESSION, fb.cycle, fb.t_s, str(exc))
            self.cycles += 1
            bad = self.safety.check_feedback(fb)
            if bad is not None:
                return bad
            if not bool(np.all(np.isfinite(fb.q_rad))):
                return StopReason(StopCause.ESTIMATE, fb.cycle, fb.t_s, "non-finite feedback")
        try:
            session.stop()
        except BerthilError as exc:
            self._stop_errors.append(str(exc))
        return None

    def _immediate(self) -> None:
        try:
            self.session.stop()
        except BerthilError as exc:
            self._stop_errors.append(str(exc))

    def _result(self, state: LoopState, reason: StopReason, run_time_s: float) -> RunResult:
        return RunResult(state, reason, self.cycles, run_time_s, tuple(self._stop_errors))
