"""External torque and force from the joint torque sensors (paper, section IV.A).

Per control cycle::

    T_meas = (counts − offset) / scale              bridge calibration, per joint [N·m]
    T_G    = φ · W(q)                               eq. (19)
    T_ext  = Dz(T_meas − T_G)                       per-joint dead zone
    F_ext  = J_SVD⁻ᵀ · T_ext                        J = USVᵀ, J_SVD⁻¹ = V S⁻¹ Uᵀ

Signs. The gauges read ``τ_sensor = G(q) − Jᵀ F_on_hand`` at rest, where ``F_on_hand``
is the force the environment applies to the hand (:mod:`berthil.emulator.world`). So
``T_ext = −Jᵀ F_on_hand = Jᵀ F_ext`` and the paper's ``F_ext = J⁻ᵀ T_ext`` is
``−F_on_hand``: the force the hand applies to the environment (the reaction to a push).
That is the sign eqs. (3) and (8) use: the reference model (8) is driven by ``−F_ext``,
i.e. it yields along the push. :class:`ExternalForceEstimate` carries both:
``f_ext_n`` (paper sign, compare with ``GroundTruth.f_ext_paper_n``) and
``force_on_hand_in_base_n = −f_ext_n`` (compare with ``GroundTruth.force_on_hand_in_base_n``).

The dead zone is the continuous one of eq. (10), per joint:
``Dz(x) = x − w`` for ``x > w``, ``x + w`` for ``x < −w``, else 0.

The inverse of the 3 × 4 position Jacobian. The least-squares force ``F`` with
``Jᵀ F ≈ T`` solves ``(J Jᵀ) F = J T``. In the eigenbasis of ``J Jᵀ = U S² Uᵀ`` (the
same U and S as the SVD of J) all three inverses the paper compares are one formula,
``F = Σ_k u_k (u_kᵀ J T) f(σ_k²)`` with

* ``svd`` (the paper's choice): ``f = 1/σ²`` for ``σ ≥ σ_min``, else 0 (the direction is
  dropped: near the elbow-straight singularity the hand cannot feel a force along the
  arm, and the estimate along that line is set to zero instead of amplified noise);
* ``pinv`` (plain pseudo-inverse ``(J Jᵀ)⁻¹ J``): ``f = 1/σ²``;
* ``damped`` (``(J Jᵀ + ρ² I)⁻¹ J``, the transpose of ``Jᵀ(J Jᵀ + ρ² I)⁻¹``): ``f = 1/(σ² + ρ²)``.

:func:`force_from_torque` computes it in scalar Python: ``J Jᵀ`` and ``J T``, the
eigenvalues of the symmetric 3 × 3 in closed form (trigonometric method), a cofactor
solve when nothing is dropped, and the dropped direction's eigenvector from a cross
product of two rows of ``J Jᵀ − σ² I`` when something is. No numpy call: a few µs,
against ~45 µs for ``numpy.linalg.svd`` (``tools/bench_external_force.py``).
:func:`force_from_torque_reference` is the numpy (``svd``/``pinv``) reference the
tests compare it with.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import CalibrationError
from berthil.calibration.regressor import GravityRegressor

FloatArray = npt.NDArray[np.float64]

_TWO_THIRDS_PI = 2.0 * math.pi / 3.0
#: Below this relative size a cross product is too short to give an eigenvector.
_CROSS_RTOL = 1e-10


class ForceInverse(str, enum.Enum):
    """How T_ext is mapped to F_ext (see the module docstring)."""

    SVD = "svd"
    PINV = "pinv"
    DAMPED = "damped"


def dead_zone(x: float, width: float) -> float:
    """Continuous dead zone (the form of eq. (10)): 0 on [−width, width], shifted outside."""
    if x > width:
        return x - width
    if x < -width:
        return x + width
    return 0.0


class ForceSolution(NamedTuple):
    """F_ext with what the inverse did.

    Attributes:
        force_n: F with ``Jᵀ F ≈ T`` [N], base frame, 3 floats.
        n_dropped: directions dropped (``svd``: singular values below σ_min), 0..3.
        min_singular_value_m_per_rad: the smallest singular value of J [m/rad];
            relative accuracy ~1e-5 while the second singular value is comparable to the
            first (this arm: one direction is lost, at the elbow-straight singularity), with
            two small ones ~1e-3 of the largest.
    """

    force_n: tuple[float, float, float]
    n_dropped: int
    min_singular_value_m_per_rad: float


def _eigvalsh3(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float
) -> tuple[float, float, float]:
    """Eigenvalues of a symmetric 3×3, descending (trigonometric closed form)."""
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    d0, d1, d2 = a00 - q, a11 - q, a22 - q
    p2 = d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, q
    p = math.sqrt(p2 / 6.0)
    k = 1.0 / p
    b00, b11, b22, b01, b02, b12 = d0 * k, d1 * k, d2 * k, a01 * k, a02 * k, a12 * k
    det_b = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
    det_b += b02 * (b01 * b12 - b11 * b02)
    r = 0.5 * det_b
    r = 1.0 if r > 1.0 else (-1.0 if r < -1.0 else r)
    phi = math.acos(r) / 3.0
    l1 = q + 2.0 * p * math.cos(phi)
    if l1 <= 0.0:
        return l1, l1, l1
    # The two smaller ones from their sum and product (trace − l1, det / l1): near a
    # repeated small pair the trigonometric l2, l3 lose half the digits, these do not.
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    s = 3.0 * q - l1
    prod = det / l1
    disc = s * s - 4.0 * prod
    l2 = 0.5 * (s + math.sqrt(disc if disc > 0.0 else 0.0))
    l3 = prod / l2 if l2 > 0.0 else 0.0
    return l1, l2, l3


def _eigvec3(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float, lam: float
) -> tuple[float, float, float] | None:
    """Unit eigenvector of a symmetric 3×3 for the simple eigenvalue ``lam``: the longest
    cross product of two rows of ``A − lam I``; None if all are too short."""
    r0 = (a00 - lam, a01, a02)
    r1 = (a01, a11 - lam, a12)
    r2 = (a02, a12, a22 - lam)
    best = (0.0, 0.0, 0.0)
    best_n2 = 0.0
    for u, v in ((r0, r1), (r0, r2), (r1, r2)):
        c = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
        n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        if n2 > best_n2:
            best, best_n2 = c, n2
    scale = max(abs(a00), abs(a11), abs(a22), abs(a01), abs(a02), abs(a12), abs(lam))
    if best_n2 <= (_CROSS_RTOL * scale * scale) ** 2:
        return None
    k = 1.0 / math.sqrt(best_n2)
    return best[0] * k, best[1] * k, best[2] * k


def _solve3(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float,
    b0: float, b1: float, b2: float,
) -> tuple[float, float, float] | None:  # fmt: skip
    """Solve the symmetric 3×3 system by cofactors; None if it is singular."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0 or not math.isfinite(det):
        return None
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    k = 1.0 / det
    return (
        (c00 * b0 + c01 * b1 + c02 * b2) * k,
        (c01 * b0 + c11 * b1 + c12 * b2) * k,
        (c02 * b0 + c12 * b1 + c22 * b2) * k,
    )


def _normal_equations(
    jacobian: Sequence[Sequence[float]], torque: Sequence[float]
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """``A = J Jᵀ`` (its upper triangle a00, a01, a02, a11, a12, a22) and ``b = J T``."""
    (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = jacobian
    t0, t1, t2, t3 = torque
    return (
        x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3,
        x0 * y0 + x1 * y1 + x2 * y2 + x3 * y3,
        x0 * z0 + x1 * z1 + x2 * z2 + x3 * z3,
        y0 * y0 + y1 * y1 + y2 * y2 + y3 * y3,
        y0 * z0 + y1 * z1 + y2 * z2 + y3 * z3,
        z0 * z0 + z1 * z1 + z2 * z2 + z3 * z3,
        x0 * t0 + x1 * t1 + x2 * t2 + x3 * t3,
        y0 * t0 + y1 * t1 + y2 * t2 + y3 * t3,
        z0 * t0 + z1 * t1 + z2 * t2 + z3 * t3,
    )


def force_if_well_conditioned(
    jacobian: Sequence[Sequence[float]],
    torque: Sequence[float],
    min_singular_value_m_per_rad: float,
) -> tuple[float, float, float] | None:
    """F = (J Jᵀ)⁻¹ J T when every singular value of J exceeds σ_min, else None.

    Then nothing is dropped and the ``svd`` inverse (with this σ_min) and ``pinv`` (σ_min
    = 0) give this same F (:func:`force_from_torque`), found without the eigenvalues:
    σ_min(J)² = λ_min(J Jᵀ) > σ_min² exactly when ``J Jᵀ − σ_min² I`` is positive
    definite, i.e. its three leading principal minors are > 0 (Sylvester's criterion).
    None (a direction to drop, a singular or non-finite system): ask
    :func:`force_from_torque`, which decides what to drop. At λ_min within rounding of
    σ_min² the two tests may decide differently; either answer is the inverse of a J
    on its threshold.

    Args:
        jacobian: J, 3 rows of 4 [m/rad]; torque: T, 4 values [N·m];
        min_singular_value_m_per_rad: σ_min [m/rad] (≥ 0).
    """
    a00, a01, a02, a11, a12, a22, b0, b1, b2 = _normal_equations(jacobian, torque)
    thr2 = min_singular_value_m_per_rad * min_singular_value_m_per_rad
    d00, d11, d22 = a00 - thr2, a11 - thr2, a22 - thr2
    minor2 = d00 * d11 - a01 * a01
    minor3 = d00 * (d11 * d22 - a12 * a12) - a01 * (a01 * d22 - a12 * a02)
    minor3 += a02 * (a01 * a12 - d11 * a02)
    if d00 > 0.0 and minor2 > 0.0 and minor3 > 0.0:  # NaN fails
        return _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
    return None


def force_from_torque(
    jacobian: Sequence[Sequence[float]],
    torque: Sequence[float],
    method: ForceInverse = ForceInverse.SVD,
    min_singular_value_m_per_rad: float = 0.0,
    damping_m_per_rad: float = 0.0,
) -> ForceSolution:
    """F with ``Jᵀ F ≈ T`` through the chosen inverse (module docstring), scalar math.

    Args:
        jacobian: J, 3 rows of 4 [m/rad] (a nested list; ``J.tolist()`` of the (3, 4)
            position Jacobian in the base frame).
        torque: T, 4 joint torques [N·m].
        method: ``svd``, ``pinv`` or ``damped``.
        min_singular_value_m_per_rad: σ_min of ``svd`` [m/rad].
        damping_m_per_rad: ρ of ``damped`` [m/rad].
    """
    a00, a01, a02, a11, a12, a22, b0, b1, b2 = _normal_equations(jacobian, torque)
    l1, l2, l3 = _eigvalsh3(a00, a01, a02, a11, a12, a22)
    sigma_min = math.sqrt(l3) if l3 > 0.0 else 0.0
    if method is ForceInverse.DAMPED:
        rho2 = damping_m_per_rad * damping_m_per_rad
        f = _solve3(a00 + rho2, a01, a02, a11 + rho2, a12, a22 + rho2, b0, b1, b2)
        return ForceSolution(f or (0.0, 0.0, 0.0), 0, sigma_min)
    if method is ForceInverse.PINV:
        thr2 = 0.0
    else:
        thr2 = min_singular_value_m_per_rad * min_singular_value_m_per_rad
    if l3 > thr2:
        f = _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2)
        if f is not None:
            return ForceSolution(f, 0, sigma_min)
    if l2 > thr2:
        # drop u3: F = (A + l1·u3 u3ᵀ)⁻¹ (b − u3 (u3·b)) = Σ_{k=1,2} u_k (u_kᵀ b) / l_k
        u = _eigvec3(a00, a01, a02, a11, a12, a22, l3)
        if u is None:
            return _fallback(jacobian, torque, thr2, sigma_min)
        ub = u[0] * b0 + u[1] * b1 + u[2] * b2
        c = l1
        f = _solve3(
            a00 + c * u[0] * u[0], a01 + c * u[0] * u[1], a02 + c * u[0] * u[2],
            a11 + c * u[1] * u[1], a12 + c * u[1] * u[2], a22 + c * u[2] * u[2],
            b0 - ub * u[0], b1 - ub * u[1], b2 - ub * u[2],
        )  # fmt: skip
        if f is None:
            return _fallback(jacobian, torque, thr2, sigma_min)
        return ForceSolution(f, 1, sigma_min)
    if l1 > thr2:
        u = _eigvec3(a00, a01, a02, a11, a12, a22, l1)
        if u is None:
            return _fallback(jacobian, torque, thr2, sigma_min)
        k = (u[0] * b0 + u[1] * b1 + u[2] * b2) / l1
        return ForceSolution((k * u[0], k * u[1], k * u[2]), 2, sigma_min)
    return ForceSolution((0.0, 0.0, 0.0), 3, sigma_min)


def _fallback(
    jacobian: Sequence[Sequence[float]], torque: Sequence[float], thr2: float, sigma_min: float
) -> ForceSolution:
    """Repeated eigenvalues at the threshold: the numpy SVD (rare, not the hot path)."""
    j = np.asarray(jacobian, dtype=np.float64)
    u, s, vt = np.linalg.svd(j, full_matrices=False)
    keep = s * s > thr2
    inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    f = u @ (inv * (vt @ np.asarray(torque, dtype=np.float64)))
    return ForceSolution((float(f[0]), float(f[1]), float(f[2])), int(np.sum(~keep)), sigma_min)


def force_from_torque_reference(
    jacobian: npt.ArrayLike,
    torque: npt.ArrayLike,
    method: ForceInverse = ForceInverse.SVD,
    min_singular_value_m_per_rad: float = 0.0,
    damping_m_per_rad: float = 0.0,
) -> FloatArray:
    """The same three inverses with numpy (``svd``, ``pinv``, ``inv``): the reference.

    ``svd``: ``J_SVD⁻ᵀ T = U S⁻¹ Vᵀ T`` over the singular values ≥ σ_min; ``pinv``:
    ``numpy.linalg.pinv(Jᵀ) T``; ``damped``: ``(J Jᵀ + ρ² I)⁻¹ J T``.
    """
    j = np.asarray(jacobian, dtype=np.float64)
    t = np.asarray(torque, dtype=np.float64)
    if method is ForceInverse.PINV:
        return np.asarray(np.linalg.pinv(j.T) @ t, dtype=np.float64)
    if method is ForceInverse.DAMPED:
        rho2 = damping_m_per_rad**2
        return np.asarray(np.linalg.solve(j @ j.T + rho2 * np.eye(3), j @ t), dtype=np.float64)
    u, s, vt = np.linalg.svd(j, full_matrices=False)
    keep = s >= min_singular_value_m_per_rad
    inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    return np.asarray(u @ (inv * (vt @ t)), dtype=np.float64)


class ExternalForceEstimate(NamedTuple):
    """One cycle's estimate (all in the base frame; joint order).

    Attributes:
        torque_measured_n_m: T_meas, shape (4,) [N·m].
        torque_gravity_n_m: T_G = φ·W(q), shape (4,) [N·m].
        torque_external_n_m: T_ext = Dz(T_meas − T_G), shape (4,) [N·m].
        f_ext_n: the paper's F_ext = J_SVD⁻ᵀ T_ext = −(force on the hand), shape (3,) [N].
        force_on_hand_in_base_n: the force the environment applies to the hand,
            −f_ext_n, shape (3,) [N].
        unexplained_torque_n_m: ‖T_ext − Jᵀ F_ext‖, the part of T_ext no force at the
            hand explains (contact elsewhere, model error) [N·m].
        n_dropped: directions the SVD inverse dropped (0: J well conditioned).
    """

    torque_measured_n_m: FloatArray
    torque_gravity_n_m: FloatArray
    torque_external_n_m: FloatArray
    f_ext_n: FloatArray
    force_on_hand_in_base_n: FloatArray
    unexplained_torque_n_m: float
    n_dropped: int


class ExternalForceValues(NamedTuple):
    """One cycle's estimate as Python floats (:meth:`ExternalForceEstimator.estimate_list`).

    Attributes:
        torque_measured_n_m, torque_gravity_n_m, torque_external_n_m: T_meas, T_G = φ·W(q),
            T_ext, 4 floats each [N·m], joint order.
        f_ext_n: the paper's F_ext = J_SVD⁻ᵀ T_ext = −(force on the hand), 3 floats [N],
            base frame.
        n_dropped: directions the SVD inverse dropped.
    """

    torque_measured_n_m: list[float]
    torque_gravity_n_m: list[float]
    torque_external_n_m: list[float]
    f_ext_n: list[float]
    n_dropped: int


class ExternalForceEstimator:
    """Bridge counts + pose + Jacobian → external torque and force, once per cycle.

    Args:
        scale_counts_per_n_m: bridge scales, 4 values [counts/(N·m)].
        offset_counts: bridge offsets, 4 values [counts].
        phi: φ of eq. (19), shape (4, p) [N·m per unit of W].
        regressor: W(q), with p terms.
        dead_zone_n_m: per-joint dead-zone half width, 4 values [N·m].
        method: the Jacobian inverse (default the paper's SVD inverse).
        min_singular_value_m_per_rad: σ_min of the SVD inverse [m/rad].
        damping_m_per_rad: ρ of the damped inverse [m/rad].

    Build it from the result files with :func:`berthil.calibration.load_estimator`.
    Scalar Python throughout (a few µs per call); not thread-safe only in the sense that
    it is immutable and needs no locking.
    """

    __slots__ = (
        "_dz",
        "_fast_sigma",
        "_g_folded",
        "_method",
        "_offset",
        "_phi",
        "_regressor",
        "_rho",
        "_scale_inv",
        "_sigma_min",
    )

    def __init__(
        self,
        *,
        scale_counts_per_n_m: Sequence[float],
        offset_counts: Sequence[float],
        phi: npt.ArrayLike,
        regressor: GravityRegressor,
        dead_zone_n_m: Sequence[float],
        method: ForceInverse = ForceInverse.SVD,
        min_singular_value_m_per_rad: float = 0.0,
        damping_m_per_rad: float = 0.0,
    ) -> None:
        phi_a = np.asarray(phi, dtype=np.float64)
        if phi_a.shape != (4, regressor.n_terms):
            raise CalibrationError(
                f"φ must have shape (4, {regressor.n_terms}) for regressor "
                f"{regressor.name!r}, got {phi_a.shape}"
            )
        if len(scale_counts_per_n_m) != 4 or len(offset_counts) != 4 or len(dead_zone_n_m) != 4:
            raise CalibrationError("scale, offset and dead zone need 4 values each")
        if any(not s > 0.0 for s in scale_counts_per_n_m):
            raise CalibrationError(f"bridge scales must be > 0, got {list(scale_counts_per_n_m)}")
        if any(not w >= 0.0 for w in dead_zone_n_m):
            raise CalibrationError(f"dead zone widths must be >= 0, got {list(dead_zone_n_m)}")
        self._scale_inv = [1.0 / float(s) for s in scale_counts_per_n_m]
        self._offset = [float(o) for o in offset_counts]
        self._phi: list[list[float]] = phi_a.tolist()
        self._regressor = regressor
        # φ·W(q) = constant + rows · (the regressor's products at q), compiled
        self._g_folded = regressor.folded_function(phi_a)
        self._dz = [float(w) for w in dead_zone_n_m]
        self._method = ForceInverse(method)
        self._sigma_min = float(min_singular_value_m_per_rad)
        self._rho = float(damping_m_per_rad)
        # σ_min of the well-conditioned shortcut (svd: its own, pinv: 0; damped: none)
        self._fast_sigma: float | None = {
            ForceInverse.SVD: self._sigma_min,
            ForceInverse.PINV: 0.0,
        }.get(self._method)

    @property
    def method(self) -> ForceInverse:
        """The Jacobian inverse in use."""
        return self._method

    def with_method(
        self, method: ForceInverse, *, damping_m_per_rad: float | None = None
    ) -> ExternalForceEstimator:
        """The same estimator with another Jacobian inverse (for comparisons)."""
        return self.replace(method=method, damping_m_per_rad=damping_m_per_rad)

    def replace(
        self,
        *,
        method: ForceInverse | None = None,
        dead_zone_n_m: Sequence[float] | None = None,
        min_singular_value_m_per_rad: float | None = None,
        damping_m_per_rad: float | None = None,
    ) -> ExternalForceEstimator:
        """The same calibration and φ with other estimation settings (None: keep)."""
        return ExternalForceEstimator(
            scale_counts_per_n_m=[1.0 / k for k in self._scale_inv],
            offset_counts=self._offset,
            phi=self._phi,
            regressor=self._regressor,
            dead_zone_n_m=self._dz if dead_zone_n_m is None else dead_zone_n_m,
            method=self._method if method is None else method,
            min_singular_value_m_per_rad=self._sigma_min
            if min_singular_value_m_per_rad is None
            else min_singular_value_m_per_rad,
            damping_m_per_rad=self._rho if damping_m_per_rad is None else damping_m_per_rad,
        )

    def measured_torque_list(self, bridge_counts: Sequence[float]) -> list[float]:
        """T_meas = (counts − offset)/scale [N·m], 4 floats (scalar math)."""
        c0, c1, c2, c3 = bridge_counts
        o, k = self._offset, self._scale_inv
        return [(c0 - o[0]) * k[0], (c1 - o[1]) * k[1], (c2 - o[2]) * k[2], (c3 - o[3]) * k[3]]

    def measured_torque_n_m(self, bridge_counts: npt.ArrayLike) -> FloatArray:
        """T_meas from raw bridge counts [N·m], shape (4,)."""
        c = np.asarray(bridge_counts, dtype=np.float64).reshape(4).tolist()
        return np.array(self.measured_torque_list(c))

    def gravity_torque_list(self, q_rad: Sequence[float]) -> list[float]:
        """T_G = φ·W(q) [N·m], 4 floats (scalar math, φ folded onto W's products)."""
        q0, q1, q2, q3 = q_rad
        return self._g_folded(q0, q1, q2, q3)

    def gravity_torque_n_m(self, q_rad: npt.ArrayLike) -> FloatArray:
        """T_G = φ·W(q) of eq. (19) [N·m], shape (4,)."""
        q = np.asarray(q_rad, dtype=np.float64).reshape(4).tolist()
        return np.array(self.gravity_torque_list(q))

    def estimate_list(
        self,
        q_rad: Sequence[float],
        bridge_counts: Sequence[float],
        jacobian: Sequence[Sequence[float]],
        known_torque_n_m: Sequence[float] | None = None,
    ) -> ExternalForceValues:
        """:meth:`estimate` on Python floats, for the control loop (no numpy call).

        Args:
            q_rad: joint angles [rad], 4 floats (``q.tolist()``).
            bridge_counts: raw bridge readings [counts], 4 numbers.
            jacobian: J(q), 3 rows of 4 floats [m/rad] (base frame).
            known_torque_n_m: body-own torques besides gravity, as for :meth:`estimate`.
        """
        c0, c1, c2, c3 = bridge_counts
        o0, o1, o2, o3 = self._offset
        s0, s1, s2, s3 = self._scale_inv
        m0, m1, m2, m3 = t_meas = [(c0 - o0) * s0, (c1 - o1) * s1, (c2 - o2) * s2, (c3 - o3) * s3]
        q0, q1, q2, q3 = q_rad
        g0, g1, g2, g3 = t_g = self._g_folded(q0, q1, q2, q3)  # eq. (19): φ·W(q)
        if known_torque_n_m is not None:
            k0, k1, k2, k3 = known_torque_n_m
            g0, g1, g2, g3 = g0 + k0, g1 + k1, g2 + k2, g3 + k3
        w0, w1, w2, w3 = self._dz
        # T_ext = Dz(T_meas − T_G − T_known), the dead zone of eq. (10) per joint
        x = m0 - g0
        e0 = x - w0 if x > w0 else (x + w0 if x < -w0 else 0.0)
        x = m1 - g1
        e1 = x - w1 if x > w1 else (x + w1 if x < -w1 else 0.0)
        x = m2 - g2
        e2 = x - w2 if x > w2 else (x + w2 if x < -w2 else 0.0)
        x = m3 - g3
        e3 = x - w3 if x > w3 else (x + w3 if x < -w3 else 0.0)
        t_ext = [e0, e1, e2, e3]
        sigma = self._fast_sigma
        if sigma is not None:  # the common case: nothing to drop
            f = force_if_well_conditioned(jacobian, t_ext, sigma)
            if f is not None:
                return ExternalForceValues(t_meas, t_g, t_ext, list(f), 0)
        sol = force_from_torque(jacobian, t_ext, self._method, self._sigma_min, self._rho)
        return ExternalForceValues(t_meas, t_g, t_ext, list(sol.force_n), sol.n_dropped)

    def estimate(
        self,
        q_rad: npt.ArrayLike,
        bridge_counts: npt.ArrayLike,
        jacobian: npt.ArrayLike,
        *,
        known_torque_n_m: Sequence[float] | None = None,
    ) -> ExternalForceEstimate:
        """T_meas, T_G, T_ext and F_ext for one cycle.

        Args:
            q_rad: joint angles [rad], shape (4,).
            bridge_counts: raw bridge readings [counts], shape (4,).
            jacobian: J(q), the end-effector position Jacobian in the base frame
                [m/rad], shape (3, 4) (``ArmModel.evaluate(...).jacobian_position``).
            known_torque_n_m: further body-own torques the gauges carry besides gravity,
                subtracted before the dead zone: ``T_ext = Dz(T_meas − T_G − T_known)``
                (the controller loop passes the link's inertial and Coriolis torques),
                4 values [N·m]; None: none.
        """
        jac = np.asarray(jacobian, dtype=np.float64).tolist()
        v = self.estimate_list(
            np.asarray(q_rad, dtype=np.float64).tolist(),
            np.asarray(bridge_counts, dtype=np.float64).tolist(),
            jac,
            known_torque_n_m,
        )
        f = v.f_ext_n
        return ExternalForceEstimate(
            torque_measured_n_m=np.array(v.torque_measured_n_m),
            torque_gravity_n_m=np.array(v.torque_gravity_n_m),
            torque_external_n_m=np.array(v.torque_external_n_m),
            f_ext_n=np.array(f),
            force_on_hand_in_base_n=np.array((-f[0], -f[1], -f[2])),
            unexplained_torque_n_m=unexplained_torque(jac, v.torque_external_n_m, f),
            n_dropped=v.n_dropped,
        )


def unexplained_torque(
    jacobian: Sequence[Sequence[float]], torque_n_m: Sequence[float], force_n: Sequence[float]
) -> float:
    """‖T − Jᵀ F‖ [N·m]: the part of the joint torques T (4) that the force F (3) at the
    hand does not explain, J 3 rows of 4 [m/rad]."""
    (a0, a1, a2, a3), (b0, b1, b2, b3), (c0, c1, c2, c3) = jacobian
    t0, t1, t2, t3 = torque_n_m
    f0, f1, f2 = force_n
    return math.sqrt(
        (t0 - a0 * f0 - b0 * f1 - c0 * f2) ** 2
        + (t1 - a1 * f0 - b1 * f1 - c1 * f2) ** 2
        + (t2 - a2 * f0 - b2 * f1 - c2 * f2) ** 2
        + (t3 - a3 * f0 - b3 * f1 - c3 * f2) ** 2
    )
