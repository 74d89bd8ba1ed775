"""The compliant reference model of eq. (8): the demand X_d that yields to the sensed force.

eq. (8), per Cartesian axis with diagonal M_s, C_s, K_s::

    M_s Ẍ_d + C_s Ẋ_d + K_s X_d = −F_ext + M_s Ẍ_r + C_s Ẋ_r + K_s X_r

**Sign of F_ext.** Everywhere in :mod:`berthil.control`, ``f_ext_paper_n`` is the
paper's F_ext: the force the joint torque sensors see, mapped to the hand
(section IV.A, F_ext = J⁻ᵀ T_ext with T_ext = T_measured − T_G). A strain gauge between
motor and link reads T_measured = G − Jᵀ F_hand at rest, so F_ext = −F_hand: the force
the hand exerts on its environment, the negative of the force the environment applies
to the hand (:attr:`berthil.emulator.truth.GroundTruth.f_ext_paper_n` is its ground
truth). With that sign, (8) written for the deviation ε = X_d − X_r,

    M_s ε̈ + C_s ε̇ + K_s ε = −F_ext = F_hand,

moves the demand *along* the push, settling at ε = F_hand / K_s: the hand yields where
it is pushed. The same sign makes the ``+F_ext`` of eq. (3) cancel the push in the task
dynamics (2). Reading F_ext in (8) as the force on the hand would pull the hand towards
whoever pushes it.

**Discretisation.** X_r and its derivatives are given analytically, so only ε is
integrated: its state (ε, ε̇) per axis is advanced with the exact zero-order-hold
discretisation of the linear second-order system, ``s⁺ = Φ s + Γ u`` with
``Φ = exp(A T)``, ``Γ = ∫₀ᵀ exp(A τ) dτ B``, computed once from the matrix exponential
of the augmented system. It is exact at the sample instants for a force held over the
period, unconditionally stable for any M_s > 0, C_s ≥ 0, K_s ≥ 0 and period, and has no
frequency warping: at 500 Hz or 1 kHz the discrete response is the analytic one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from berthil.config.schema import ReferenceModelConfig

FloatArray = npt.NDArray[np.float64]

#: Per axis: (φ00, φ01, φ10, φ11, γ0, γ1, 1/m, c/m, k/m).
AxisCoefficients = tuple[float, float, float, float, float, float, float, float, float]


def expm(a: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring of a 20-term Taylor series.

    For the small, well-scaled matrices of this module (norm scaled below 0.5, where
    the series' remainder is below 1e-25); used at construction only.
    """
    a = np.asarray(a, dtype=np.float64)
    norm = float(np.abs(a).sum(axis=1).max()) if a.size else 0.0
    squarings = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    scaled = a / 2.0**squarings
    term = np.eye(a.shape[0])
    result = np.eye(a.shape[0])
    for k in range(1, 21):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def discretise_axis(
    mass_kg: float, damping_n_s_per_m: float, stiffness_n_per_m: float, period_s: float
) -> AxisCoefficients:
    """Exact zero-order-hold discretisation of one axis of eq. (8).

    Continuous: d/dt (ε, ε̇) = A (ε, ε̇) + B u with A = [[0, 1], [−k/m, −c/m]],
    B = [0, 1/m] and u = −F_ext [N]. Returns Φ = exp(A T) and Γ = ∫₀ᵀ exp(A τ) dτ B
    (from the exponential of the augmented 3×3 matrix [[A, B], [0, 0]] T), plus 1/m,
    c/m, k/m for the acceleration.

    Raises:
        ValueError: m ≤ 0, c < 0, k < 0, period ≤ 0 or a non-finite value.
    """
    values = (mass_kg, damping_n_s_per_m, stiffness_n_per_m, period_s)
    if not all(math.isfinite(x) for x in values):
        raise ValueError(f"reference model axis needs finite values, got {values}")
    if mass_kg <= 0.0 or damping_n_s_per_m < 0.0 or stiffness_n_per_m < 0.0 or period_s <= 0.0:
        raise ValueError(
            "reference model axis needs mass_kg > 0, damping_n_s_per_m >= 0,"
            f" stiffness_n_per_m >= 0, period_s > 0; got {values}"
        )
    inv_m = 1.0 / mass_kg
    c_m = damping_n_s_per_m * inv_m
    k_m = stiffness_n_per_m * inv_m
    aug = np.array([[0.0, 1.0, 0.0], [-k_m, -c_m, inv_m], [0.0, 0.0, 0.0]]) * period_s
    e = expm(aug)
    return (
        float(e[0, 0]),
        float(e[0, 1]),
        float(e[1, 0]),
        float(e[1, 1]),
        float(e[0, 2]),
        float(e[1, 2]),
        inv_m,
        c_m,
        k_m,
    )


class ReferenceModel:
    """The reference mass-spring-damper of eq. (8), one independent axis per x, y, z.

    Holds the deviation ε = X_d − X_r and its rate (base frame, [m], [m/s]); each
    :meth:`advance` returns the demand at the current sample and moves ε one period on.

    Args:
        mass_kg: diagonal of M_s [kg], 3 values (x, y, z).
        damping_n_s_per_m: diagonal of C_s [N·s/m].
        stiffness_n_per_m: diagonal of K_s [N/m].
        period_s: control period T [s].
    """

    __slots__ = ("_axes", "deviation_m", "deviation_rate_m_per_s", "period_s")

    def __init__(
        self,
        mass_kg: Sequence[float],
        damping_n_s_per_m: Sequence[float],
        stiffness_n_per_m: Sequence[float],
        period_s: float,
    ) -> None:
        if not len(mass_kg) == len(damping_n_s_per_m) == len(stiffness_n_per_m) == 3:
            raise ValueError("reference model needs 3 values (x, y, z) for M_s, C_s and K_s")
        self.period_s = float(period_s)
        self._axes: tuple[AxisCoefficients, ...] = tuple(
            discretise_axis(float(m), float(c), float(k), self.period_s)
            for m, c, k in zip(mass_kg, damping_n_s_per_m, stiffness_n_per_m, strict=True)
        )
        self.deviation_m: list[float] = [0.0, 0.0, 0.0]
        self.deviation_rate_m_per_s: list[float] = [0.0, 0.0, 0.0]

    @classmethod
    def from_config(cls, config: ReferenceModelConfig, period_s: float) -> ReferenceModel:
        """From the ``controller.reference`` section."""
        return cls(config.mass_kg, config.damping_n_s_per_m, config.stiffness_n_per_m, period_s)

    def reset(self) -> None:
        """ε = 0, ε̇ = 0: the demand starts on the reference."""
        self.deviation_m = [0.0, 0.0, 0.0]
        self.deviation_rate_m_per_s = [0.0, 0.0, 0.0]

    def advance(
        self,
        x_r: Sequence[float],
        xd_r: Sequence[float],
        xdd_r: Sequence[float],
        f_ext_paper_n: Sequence[float],
    ) -> tuple[list[float], list[float], list[float]]:
        """Demand at this sample from eq. (8), then ε advanced one period with F_ext held.

        Args:
            x_r, xd_r, xdd_r: X_r [m], Ẋ_r [m/s], Ẍ_r [m/s²] at this sample, 3 each.
            f_ext_paper_n: the paper's F_ext [N] (= −force on the hand, see the module
                docstring), held over the coming period.

        Returns:
            (X_d [m], Ẋ_d [m/s], Ẍ_d [m/s²]) at this sample, lists of 3 floats.
        """
        (e0, e1, e2), (r0, r1, r2) = self.deviation_m, self.deviation_rate_m_per_s
        fe0, fe1, fe2 = f_ext_paper_n
        u0, u1, u2 = -fe0, -fe1, -fe2  # eq. (8)
        ax, ay, az = self._axes
        xp00, xp01, xp10, xp11, xg0, xg1, x_im, x_cm, x_km = ax
        yp00, yp01, yp10, yp11, yg0, yg1, y_im, y_cm, y_km = ay
        zp00, zp01, zp10, zp11, zg0, zg1, z_im, z_cm, z_km = az
        xr0, xr1, xr2 = x_r
        vr0, vr1, vr2 = xd_r
        ar0, ar1, ar2 = xdd_r
        x_d = [xr0 + e0, xr1 + e1, xr2 + e2]
        xd_d = [vr0 + r0, vr1 + r1, vr2 + r2]
        # Ẍ_d = Ẍ_r + ε̈, M_s ε̈ = −F_ext − C_s ε̇ − K_s ε
        xdd_d = [
            ar0 + u0 * x_im - x_cm * r0 - x_km * e0,
            ar1 + u1 * y_im - y_cm * r1 - y_km * e1,
            ar2 + u2 * z_im - z_cm * r2 - z_km * e2,
        ]
        # (ε, ε̇)⁺ = Φ (ε, ε̇) + Γ u, u held over the period
        self.deviation_m = [
            xp00 * e0 + xp01 * r0 + xg0 * u0,
            yp00 * e1 + yp01 * r1 + yg0 * u1,
            zp00 * e2 + zp01 * r2 + zg0 * u2,
        ]
        self.deviation_rate_m_per_s = [
            xp10 * e0 + xp11 * r0 + xg1 * u0,
            yp10 * e1 + yp11 * r1 + yg1 * u1,
            zp10 * e2 + zp11 * r2 + zg1 * u2,
        ]
        return x_d, xd_d, xdd_d
