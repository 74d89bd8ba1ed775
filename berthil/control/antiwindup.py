"""The anti-windup compensator of section III: dead zone (10) and scheduling element (11).

The blend (17) and the saturation (18) act on the control law's vectors and live in
:mod:`berthil.control.law`; these scalar functions are shared by it and by the
reference implementation the tests compare it with.
"""

from __future__ import annotations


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
