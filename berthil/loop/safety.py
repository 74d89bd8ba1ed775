"""The controller's safety layer: what stops the arm, and how.

Two stop categories (README, "The loop"):

* **controlled** — the arm is healthy but must not go on: hold the pose against gravity
  with the joint hold (:class:`~berthil.control.hold.JointHold`, no torque sensor needed)
  for ``controller.safety.stop_hold_s``, then disable (the brakes engage). Causes: the
  run finished, an operator stop (Ctrl-C, SIGTERM), a joint beyond its limit, the hand
  faster than the Cartesian speed limit, an estimate non-finite or beyond its bound, the
  control law failing (singular pose, non-finite torque), the path refused at start;
* **immediate** — the drives or the bus cannot be trusted: 0 mA with enable off at once
  (:meth:`Session.stop <berthil.session.base.Session.stop>`). Causes: feedback lost, a
  drive fault, a bus error, the session failing.

Pure: the checks read feedback, the estimate and the controller's state; they decide,
the loop acts.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from berthil.bus.errors import BusError
from berthil.config.schema import ControllerSafetyConfig
from berthil.control.law import ComplianceController
from berthil.driver.errors import DriveFault, FaultReason
from berthil.driver.types import DriverState, FeedbackSet


class StopCategory(enum.Enum):
    """How the arm is stopped."""

    CONTROLLED = "controlled"
    """Hold the pose against gravity, then disable."""
    IMMEDIATE = "immediate"
    """0 mA with enable off at once."""


class StopCause(enum.Enum):
    """Why the arm is stopped; each cause has one category (:attr:`category`)."""

    FINISHED = "finished"
    OPERATOR = "operator"
    PATH_REFUSED = "path_refused"
    JOINT_LIMIT = "joint_limit"
    SPEED = "speed"
    ESTIMATE = "estimate"
    CONTROL_LAW = "control_law"
    FEEDBACK_LOST = "feedback_lost"
    DRIVE_FAULT = "drive_fault"
    BUS_ERROR = "bus_error"
    SESSION = "session"

    @property
    def category(self) -> StopCategory:
        if self in _IMMEDIATE:
            return StopCategory.IMMEDIATE
        return StopCategory.CONTROLLED


_IMMEDIATE = frozenset(
    {StopCause.FEEDBACK_LOST, StopCause.DRIVE_FAULT, StopCause.BUS_ERROR, StopCause.SESSION}
)


@dataclass(frozen=True, slots=True)
class StopReason:
    """A decision to stop.

    Attributes:
        cause: why.
        cycle: the feedback cycle it was decided on.
        t_s: session clock time of that cycle [s].
        message: what was seen, with the numbers.
    """

    cause: StopCause
    cycle: int
    t_s: float
    message: str

    @property
    def category(self) -> StopCategory:
        return self.cause.category

    def __str__(self) -> str:
        kind = f"{self.cause.value} ({self.category.value} stop)"
        return f"{kind} at t = {self.t_s:.3f} s: {self.message}"


def _norm3x3(rows: Sequence[Sequence[float]]) -> float:
    """Frobenius norm of 3 rows of 3 floats (NaN propagates; ±inf gives inf)."""
    (a, b, c), (d, e, f), (g, h, i) = rows
    return math.sqrt(a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i)


class SafetyMonitor:
    """The checks of one run.

    Args:
        config: ``controller.safety``.
        lower_rad, upper_rad: joint limits [rad], joint order.
        joint_names: names for the messages.

    Every check runs every cycle on Python floats; the common case (nothing wrong) costs
    a few comparisons, the messages are built only when a check fails.
    """

    def __init__(
        self,
        config: ControllerSafetyConfig,
        lower_rad: Sequence[float],
        upper_rad: Sequence[float],
        joint_names: Sequence[str],
    ) -> None:
        margin = math.radians(config.joint_limit_margin_deg)
        self.config = config
        self.joint_names = tuple(joint_names)
        self._lower = [float(x) + margin for x in lower_rad]
        self._upper = [float(x) - margin for x in upper_rad]
        self._armed = [False] * len(self._lower)
        self._all_armed = False
        self._speed_limit = config.cartesian_speed_limit_m_per_s
        self._f_ext_bound = config.f_ext_bound_n
        self._estimate_bounds = (
            config.f_hat_bound_n,
            config.a_hat_bound_kg,
            config.b_hat_bound_n_s_per_m,
            config.k_hat_bound_n_s_per_m,
        )

    def reset(self) -> None:
        """A new run: every joint's limit check waits until the joint is inside the margin."""
        self._armed = [False] * len(self._lower)
        self._all_armed = False

    def check_feedback(self, fb: FeedbackSet) -> StopReason | None:
        """Immediate causes: the client latched a fault or left ENABLED."""
        if fb.state is DriverState.ENABLED and not fb.faults:
            return None
        for fault in fb.faults:
            if isinstance(fault, BusError):
                return StopReason(StopCause.BUS_ERROR, fb.cycle, fb.t_s, str(fault))
            if isinstance(fault, DriveFault) and fault.reason in (
                FaultReason.FEEDBACK_LOST,
                FaultReason.HEARTBEAT_LOST,
            ):
                return StopReason(StopCause.FEEDBACK_LOST, fb.cycle, fb.t_s, str(fault))
        if fb.faults:
            text = "; ".join(str(f) for f in fb.faults)
            return StopReason(StopCause.DRIVE_FAULT, fb.cycle, fb.t_s, text)
        return StopReason(
            StopCause.DRIVE_FAULT, fb.cycle, fb.t_s, f"drive client left ENABLED: {fb.state.value}"
        )

    def check_state(self, fb: FeedbackSet, f_ext_n: Sequence[float]) -> StopReason | None:
        """Controlled causes seen in the measurements: limits, non-finite values, |F_ext|.

        A joint closer than ``joint_limit_margin_deg`` to a limit is a breach, once it has
        been inside that margin in this run: a joint that starts on its limit (the
        neutral abduction sits on +45°) is checked from when it has moved away.
        """
        q = fb.q_rad.tolist()
        v = fb.v_rad_s.tolist()
        # A sum is finite only if every term is (NaN and ±inf propagate); finite values
        # whose sum overflows are told apart by the element-wise check.
        if not math.isfinite(sum(q) + sum(v)) and not all(map(math.isfinite, q + v)):
            return StopReason(
                StopCause.ESTIMATE, fb.cycle, fb.t_s, f"non-finite feedback q = {q}, q̇ = {v}"
            )
        for x, lo, hi in zip(q, self._lower, self._upper, strict=True):
            if not lo <= x <= hi:
                reason = self._limits(fb, q)
                if reason is not None:
                    return reason
                break
        else:  # every joint inside its margin: every one armed
            if not self._all_armed:
                self._armed = [True] * len(self._armed)
                self._all_armed = True
        f0, f1, f2 = f_ext_n
        f = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        if not f <= self._f_ext_bound:  # NaN too
            return StopReason(
                StopCause.ESTIMATE,
                fb.cycle,
                fb.t_s,
                f"|F_ext| = {f:.1f} N beyond {self.config.f_ext_bound_n:g} N (or non-finite)",
            )
        return None

    def _limits(self, fb: FeedbackSet, q: list[float]) -> StopReason | None:
        """Some joint is outside its margin: arm those inside, stop for an armed one outside."""
        armed = self._armed
        for i, x in enumerate(q):
            inside = self._lower[i] <= x <= self._upper[i]
            if inside:
                armed[i] = True
            elif armed[i]:
                lim = self._lower[i] if x < self._lower[i] else self._upper[i]
                return StopReason(
                    StopCause.JOINT_LIMIT,
                    fb.cycle,
                    fb.t_s,
                    f"{self.joint_names[i]} at {math.degrees(x):.3f}° has passed"
                    f" {math.degrees(lim):.2f}° ({self.config.joint_limit_margin_deg:g}° inside"
                    " its limit)",
                )
        return None

    def check_control(self, fb: FeedbackSet, ctl: ComplianceController) -> StopReason | None:
        """Controlled causes seen by the law: Cartesian speed, the adaptive estimates."""
        x0, x1, x2 = ctl.xdot_m_per_s
        speed = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        c = self.config
        if not speed <= self._speed_limit:
            return StopReason(
                StopCause.SPEED,
                fb.cycle,
                fb.t_s,
                f"hand speed {speed * 1e3:.0f} mm/s beyond"
                f" {c.cartesian_speed_limit_m_per_s * 1e3:.0f} mm/s",
            )
        f0, f1, f2 = ctl.f_hat
        f_hat = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        a_hat = _norm3x3(ctl.a_hat)
        b_hat = _norm3x3(ctl.b_hat)
        k_hat = _norm3x3(ctl.k_hat)
        f_bound, a_bound, b_bound, k_bound = self._estimate_bounds
        if f_hat <= f_bound and a_hat <= a_bound and b_hat <= b_bound and k_hat <= k_bound:
            return None  # NaN fails every comparison
        for name, value, bound in (
            ("‖f̂‖", f_hat, c.f_hat_bound_n),
            ("‖Â‖", a_hat, c.a_hat_bound_kg),
            ("‖B̂‖", b_hat, c.b_hat_bound_n_s_per_m),
            ("‖K̂‖", k_hat, c.k_hat_bound_n_s_per_m),
        ):
            if not value <= bound:
                return StopReason(
                    StopCause.ESTIMATE,
                    fb.cycle,
                    fb.t_s,
                    f"{name} = {value:.4g} beyond {bound:g} (or non-finite)",
                )
        return None  # not reached: the comparisons above are the same


def finite_currents(current_ma: Sequence[float]) -> bool:
    """Every command finite (the last guard before the wire; NaN or ±inf anywhere fails)."""
    return all(math.isfinite(x) for x in current_ma)
