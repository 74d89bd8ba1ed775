"""The anti-windup compensator of section III: dead zone (10) and scheduling element (11),
and the bound on the approach speed ‖Λe‖ (an addition to the paper).

The blend (17) and the saturation (18) act on the control law's vectors and live in
:mod:`berthil.control.law` (which also inlines :func:`bounded_approach` on floats);
these functions are the readable form, shared by it and by the reference
implementation the tests compare it with.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def dead_zone(norm_f_n: float, k_f_n: float) -> float:
    """eq. (10): DZ_Kf(‖F‖) = ‖F‖ − K_f above the artificial limit K_f, else 0 [N]."""
    return norm_f_n - k_f_n if norm_f_n > k_f_n else 0.0


def scheduling(dz_n: float, k_f_n: float, delta: float) -> float:
    """eq. (11): c = K_f² δ / ((K_f + DZ)(K_f δ + DZ)), smooth, 1 at DZ = 0, → 0 as DZ → ∞.

    Args:
        dz_n: DZ_Kf(‖F‖) ≥ 0 [N] from :func:`dead_zone`.
        k_f_n: K_f > 0 [N].
        delta: δ > 0; the smaller, the faster c falls once ‖F‖ passes K_f.
    """
    return k_f_n * k_f_n * delta / ((k_f_n + dz_n) * (k_f_n * delta + dz_n))


def bounded_approach(
    lam_e: npt.ArrayLike, lam_e_dot: npt.ArrayLike, speed_m_per_s: float
) -> tuple[FloatArray, FloatArray]:
    """Λe and its rate Λė with ‖Λe‖ bounded to v (``anti_windup.approach_speed_m_per_s``).

    Within the bound both pass unchanged. Beyond it Λe → v u with u = Λe/‖Λe‖, and the
    rate is that of the bounded vector, d(v u)/dt = (v/‖Λe‖)(I − u uᵀ) Λė: only the
    turning of u remains. Used in r = ė + Λe, Ẋ*_d = Ẋ_d + Λe and Ẍ*_d = Ẍ_d + Λė (after
    eq. (3)), the sliding surface r = 0 then asks the hand to approach X_d at v at most
    (the velocity saturation of Khatib's operational-space formulation, 1987).

    Args:
        lam_e: Λe [m/s], shape (3,).
        lam_e_dot: Λė [m/s²], shape (3,).
        speed_m_per_s: v > 0 [m/s].

    Returns:
        (Λe, Λė) bounded, new arrays of shape (3,).
    """
    le = np.array(lam_e, dtype=np.float64)
    led = np.array(lam_e_dot, dtype=np.float64)
    norm = float(np.linalg.norm(le))
    if norm <= speed_m_per_s:
        return le, led
    u = le / norm
    return speed_m_per_s * u, speed_m_per_s / norm * (led - u * float(u @ led))
