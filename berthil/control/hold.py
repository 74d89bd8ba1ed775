"""Joint-space hold in current mode: gravity from the model, a joint PD on the encoders.

Per cycle, per joint::

    τ = G(q) − m·Jᵀ(q)·g⃗ + K ⊙ (q* − q) + D ⊙ (q̇* − q̇)        [N·m]
    i = clip(τ / (k_t · gear), −i_max, +i_max)                   [mA]

``G`` is the model's gravity vector (eq. (1)), ``m`` a known payload hung at the hand
(``g⃗ = (0, 0, −9.81) m/s²``, so the weight's torque is ``+m g Jᵀ e_z``), ``q*``, ``q̇*`` the
target and its velocity (a :class:`MinimumJerkMove` when moving), ``K``, ``D`` diagonal
gains. It needs no torque sensor and so no calibration: the bridge calibration holds its
poses with it, the φ identification drives its excitation trajectory with it, and the
controller's controlled stop holds the arm with it. Torque → current through
:class:`~berthil.drives.DriveSet`, saturated at each drive's current limit.

Pure: numpy and the arm model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from berthil.config.calibration_schema import HoldConfig
from berthil.drives import DriveSet
from berthil.errors import BerthilError
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class HoldGains:
    """Diagonal joint PD gains, joint order.

    Attributes:
        stiffness_n_m_per_rad: K, 4 values [N·m/rad].
        damping_n_m_s_per_rad: D, 4 values [N·m·s/rad].
    """

    stiffness_n_m_per_rad: tuple[float, ...]
    damping_n_m_s_per_rad: tuple[float, ...]

    @classmethod
    def from_config(cls, config: HoldConfig) -> HoldGains:
        """From ``calibration.hold``."""
        return cls(config.stiffness_n_m_per_rad, config.damping_n_m_s_per_rad)


class HoldCommand(NamedTuple):
    """One cycle of the hold law.

    Attributes:
        current_ma: the currents to command, saturated [mA], shape (4,).
        torque_n_m: the law's joint torque before saturation [N·m], shape (4,).
        saturated: the current limit clipped this joint, bool (4,).
    """

    current_ma: FloatArray
    torque_n_m: FloatArray
    saturated: BoolArray


class JointHold:
    """The hold law above for one arm.

    Args:
        model: the arm model (G and J).
        drives: the drives (torque per current, current limits), model joint order.
        gains: K and D.

    Raises:
        BerthilError: gains of the wrong length or negative.
        ConfigError: the drives' joints are not the model's.
    """

    def __init__(self, model: ArmModel, drives: DriveSet, gains: HoldGains) -> None:
        drives.check_joint_names(model.joint_names, "drive parameters")
        k = np.asarray(gains.stiffness_n_m_per_rad, dtype=np.float64)
        d = np.asarray(gains.damping_n_m_s_per_rad, dtype=np.float64)
        if k.shape != (model.nq,) or d.shape != (model.nq,) or np.any(k < 0) or np.any(d < 0):
            raise BerthilError(
                f"hold gains need {model.nq} non-negative values each, got {gains!r}"
            )
        self._model = model
        self._drives = drives
        self._k = k
        self._d = d
        self._gravity = model.gravity_in_base_m_per_s2
        self._limit = drives.current_limit_ma

    @property
    def gains(self) -> HoldGains:
        return HoldGains(tuple(self._k.tolist()), tuple(self._d.tolist()))

    def feedforward_torque_n_m(self, q_rad: FloatArray, payload_mass_kg: float = 0.0) -> FloatArray:
        """``G(q) − m·Jᵀ(q)·g⃗``: the torque that holds the arm (and payload) still [N·m]."""
        tau = self._model.gravity(q_rad)
        if payload_mass_kg != 0.0:
            tau -= payload_mass_kg * (self._model.jacobian_position(q_rad).T @ self._gravity)
        return tau

    def command(
        self,
        q_rad: npt.ArrayLike,
        v_rad_per_s: npt.ArrayLike,
        q_target_rad: npt.ArrayLike,
        *,
        v_target_rad_per_s: npt.ArrayLike | None = None,
        payload_mass_kg: float = 0.0,
    ) -> HoldCommand:
        """The currents that hold (or move along) the target.

        Args:
            q_rad: measured joint angles [rad], shape (4,).
            v_rad_per_s: measured joint velocities [rad/s], shape (4,).
            q_target_rad: target angles [rad], shape (4,).
            v_target_rad_per_s: target velocities [rad/s], shape (4,); default zero.
            payload_mass_kg: known mass hung at the hand [kg].
        """
        q = np.asarray(q_rad, dtype=np.float64)
        v = np.asarray(v_rad_per_s, dtype=np.float64)
        qt = np.asarray(q_target_rad, dtype=np.float64)
        tau = self.feedforward_torque_n_m(q, payload_mass_kg)
        tau += self._k * (qt - q)
        if v_target_rad_per_s is None:
            tau -= self._d * v
        else:
            tau += self._d * (np.asarray(v_target_rad_per_s, dtype=np.float64) - v)
        current = self._drives.torque_n_m_to_current_ma(tau)
        saturated = np.abs(current) > self._limit
        return HoldCommand(np.clip(current, -self._limit, self._limit), tau, saturated)


class MinimumJerkMove:
    """A joint-space move from ``q_start`` to ``q_end`` along the minimum-jerk profile
    ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` (zero velocity and acceleration at both ends).

    Args:
        q_start_rad: start [rad], shape (4,).
        q_end_rad: end [rad], shape (4,).
        max_speed_rad_per_s: the fastest joint's peak speed [rad/s] (peak = 1.875 Δq/T).
        start_time_s: when the move begins [s].
        min_duration_s: shortest move [s].
    """

    def __init__(
        self,
        q_start_rad: npt.ArrayLike,
        q_end_rad: npt.ArrayLike,
        max_speed_rad_per_s: float,
        *,
        start_time_s: float = 0.0,
        min_duration_s: float = 0.1,
    ) -> None:
        if not (max_speed_rad_per_s > 0.0 and math.isfinite(max_speed_rad_per_s)):
            raise BerthilError(f"max speed must be > 0 rad/s, got {max_speed_rad_per_s!r}")
        self.q_start_rad = np.array(q_start_rad, dtype=np.float64)
        self.q_end_rad = np.array(q_end_rad, dtype=np.float64)
        self._delta = self.q_end_rad - self.q_start_rad
        span = float(np.max(np.abs(self._delta))) if self._delta.size else 0.0
        self.duration_s = max(1.875 * span / max_speed_rad_per_s, min_duration_s)
        self.start_time_s = float(start_time_s)

    @property
    def end_time_s(self) -> float:
        return self.start_time_s + self.duration_s

    def sample(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Target angle [rad] and velocity [rad/s] at time ``t_s``, shapes (4,)."""
        tau = (t_s - self.start_time_s) / self.duration_s
        if tau <= 0.0:
            return self.q_start_rad.copy(), np.zeros_like(self._delta)
        if tau >= 1.0:
            return self.q_end_rad.copy(), np.zeros_like(self._delta)
        t2 = tau * tau
        s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
        ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2) / self.duration_s
        return self.q_start_rad + s * self._delta, ds * self._delta
