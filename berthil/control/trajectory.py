"""Reference trajectories X_r(t) for eq. (8), with analytic Ẋ_r and Ẍ_r.

Every trajectory starts where the hand is (``start_in_base_m``, the measured X when the
controller starts) and moves to its path with a quintic approach (zero velocity and
acceleration at both ends), so the demand never jumps:

* :class:`HoldTrajectory`: approach a point, then hold it (pushes of Figs. 5-6);
* :class:`CircleXZTrajectory`: approach the circle's first point, then the Fig. 4 circle
  in the X-Z plane, ``x = c_x + R cos θ``, ``y = c_y``, ``z = c_z + R sin θ``, whose
  angular speed θ̇ ramps smoothly from 0 to 2π f over ``spin_up_s``.

Times [s] are from the controller's start; positions in the base frame [m].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

from berthil.config.schema import TrajectoryConfig

Sample = tuple[list[float], list[float], list[float]]
"""(X_r [m], Ẋ_r [m/s], Ẍ_r [m/s²]), 3 floats each."""


class Trajectory(Protocol):
    """A reference X_r(t) with its derivatives."""

    @property
    def check_horizon_s(self) -> float:
        """Time after which the path repeats what came before (for the path check) [s]."""
        ...

    def sample(self, t_s: float) -> Sample:
        """X_r, Ẋ_r, Ẍ_r at ``t_s`` [s] since the start."""
        ...


def _quintic(t_s: float, duration_s: float) -> tuple[float, float, float]:
    """s, ṡ, s̈ of the minimum-jerk blend s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, τ = t/T, clamped."""
    if t_s <= 0.0:
        return 0.0, 0.0, 0.0
    if t_s >= duration_s:
        return 1.0, 0.0, 0.0
    tau = t_s / duration_s
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    sd = 30.0 * t2 * (1.0 - tau) * (1.0 - tau) / duration_s
    sdd = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (duration_s * duration_s)
    return s, sd, sdd


class _Approach:
    """The quintic move from the start position to a target over ``approach_s``."""

    __slots__ = ("approach_s", "delta", "start")

    def __init__(
        self, start_in_base_m: Sequence[float], target_in_base_m: Sequence[float], approach_s: float
    ) -> None:
        if len(start_in_base_m) != 3 or len(target_in_base_m) != 3:
            raise ValueError("trajectory positions need 3 coordinates (x, y, z) [m]")
        if not approach_s > 0.0:
            raise ValueError(f"approach_s must be > 0, got {approach_s}")
        self.start = [float(x) for x in start_in_base_m]
        self.delta = [float(t) - s for t, s in zip(target_in_base_m, self.start, strict=True)]
        self.approach_s = float(approach_s)

    def sample(self, t_s: float) -> Sample:
        s, sd, sdd = _quintic(t_s, self.approach_s)
        (p0, p1, p2), (d0, d1, d2) = self.start, self.delta
        return (
            [p0 + s * d0, p1 + s * d1, p2 + s * d2],
            [sd * d0, sd * d1, sd * d2],
            [sdd * d0, sdd * d1, sdd * d2],
        )


class HoldTrajectory:
    """Approach ``point_in_base_m`` over ``approach_s``, then hold it."""

    def __init__(
        self, start_in_base_m: Sequence[float], point_in_base_m: Sequence[float], approach_s: float
    ) -> None:
        self._approach = _Approach(start_in_base_m, point_in_base_m, approach_s)
        self.point_in_base_m = [float(x) for x in point_in_base_m]

    @property
    def check_horizon_s(self) -> float:
        return self._approach.approach_s

    def sample(self, t_s: float) -> Sample:
        if t_s >= self._approach.approach_s:
            return list(self.point_in_base_m), [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        return self._approach.sample(t_s)


class CircleXZTrajectory:
    """The Fig. 4 circle: cosine in x, sine in z, constant y, after a quintic approach.

    Args:
        start_in_base_m: where the hand is at t = 0 [m].
        center_in_base_m: the circle's centre c [m].
        radius_m: R [m]; the first point is c + (R, 0, 0).
        frequency_hz: revolutions per second once spun up.
        approach_s: duration of the move to the first point [s].
        spin_up_s: θ̇ = ω (3σ² − 2σ³), σ = (t − approach_s)/spin_up_s, over this time [s].
    """

    def __init__(
        self,
        start_in_base_m: Sequence[float],
        center_in_base_m: Sequence[float],
        radius_m: float,
        frequency_hz: float,
        approach_s: float,
        spin_up_s: float,
    ) -> None:
        if len(center_in_base_m) != 3:
            raise ValueError("circle centre needs 3 coordinates (x, y, z) [m]")
        if radius_m < 0.0 or frequency_hz < 0.0 or not spin_up_s > 0.0:
            raise ValueError(
                "circle needs radius_m >= 0, frequency_hz >= 0 and spin_up_s > 0, got"
                f" {radius_m}, {frequency_hz}, {spin_up_s}"
            )
        self.center_in_base_m = [float(x) for x in center_in_base_m]
        self.radius_m = float(radius_m)
        self.frequency_hz = float(frequency_hz)
        self.spin_up_s = float(spin_up_s)
        cx, cy, cz = self.center_in_base_m
        self._approach = _Approach(start_in_base_m, [cx + self.radius_m, cy, cz], approach_s)

    @property
    def check_horizon_s(self) -> float:
        period = 1.0 / self.frequency_hz if self.frequency_hz > 0.0 else 0.0
        return self._approach.approach_s + self.spin_up_s + period

    def phase(self, t_s: float) -> tuple[float, float, float]:
        """θ [rad], θ̇ [rad/s], θ̈ [rad/s²] at ``t_s``."""
        omega = 2.0 * math.pi * self.frequency_hz
        t = t_s - self._approach.approach_s
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        ts = self.spin_up_s
        if t >= ts:
            return omega * (0.5 * ts + (t - ts)), omega, 0.0
        sig = t / ts
        s2 = sig * sig
        # θ̇ = ω (3σ² − 2σ³) integrates to θ = ω T_s (σ³ − σ⁴/2).
        return (
            omega * ts * s2 * sig * (1.0 - 0.5 * sig),
            omega * s2 * (3.0 - 2.0 * sig),
            omega * 6.0 * sig * (1.0 - sig) / ts,
        )

    def sample(self, t_s: float) -> Sample:
        if t_s < self._approach.approach_s:
            return self._approach.sample(t_s)
        th, thd, thdd = self.phase(t_s)
        ct, st = math.cos(th), math.sin(th)
        r = self.radius_m
        cx, cy, cz = self.center_in_base_m
        return (
            [cx + r * ct, cy, cz + r * st],
            [-r * thd * st, 0.0, r * thd * ct],
            [-r * (thdd * st + thd * thd * ct), 0.0, r * (thdd * ct - thd * thd * st)],
        )


def trajectory_from_config(
    config: TrajectoryConfig, start_in_base_m: Sequence[float]
) -> HoldTrajectory | CircleXZTrajectory:
    """The ``controller.trajectory`` section's X_r(t), starting at the hand's position."""
    if config.kind == "hold":
        point = start_in_base_m if config.center_in_base_m is None else config.center_in_base_m
        return HoldTrajectory(start_in_base_m, point, config.approach_s)
    if config.center_in_base_m is None:  # the schema refuses this; keep mypy and callers honest
        raise ValueError("a circle_xz trajectory needs controller.trajectory.center_in_base_m")
    return CircleXZTrajectory(
        start_in_base_m,
        config.center_in_base_m,
        config.radius_m,
        config.frequency_hz,
        config.approach_s,
        config.spin_up_s,
    )
