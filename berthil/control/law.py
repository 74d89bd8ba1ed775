"""The adaptive compliance control law of the paper, eqs. (3)-(18), one cycle at a time.

One :meth:`ComplianceController.step` is all the math of one control cycle:

1. model terms at q: X, J, G, ∂G/∂q, M (:class:`~berthil.model.terms.CycleTerms`);
   Ẋ = J q̇;
2. reference model (8): X_d, Ẋ_d, Ẍ_d from X_r, Ẋ_r, Ẍ_r and the sensed F_ext
   (:class:`~berthil.control.reference_model.ReferenceModel`);
3. errors: e = X_d − X, ė = Ẋ_d − Ẋ, filtered error r = ė + Λe, modified demand
   Ẋ*_d = Ẋ_d + Λe and Ẍ*_d = Ẍ_d + Λė; with ``anti_windup.approach_speed_m_per_s``
   = v, Λe is bounded to ‖Λe‖ ≤ v (below);
4. adaptive Cartesian force (3): F = Â Ẍ*_d + B̂ Ẋ*_d + f̂ + F_ext + (2k + K̂) r;
5. anti-windup (10), (11), (17): DZ = max(‖F‖ − K_f, 0), c(DZ), F̂ = cF + (1 − c) K_f r/‖r‖;
6. posture torque T_p (:mod:`berthil.control.posture`) through Nᵀ = I − Jᵀ J̄ᵀ (9),
   J̄ = M⁻¹ Jᵀ A, A = (J M⁻¹ Jᵀ)⁻¹; computed in closed form from J's one-dimensional
   null space n: Nᵀ T_p = M n (nᵀ T_p) / (nᵀ M n), no inverse at all;
7. joint torque (18): T = Sat(Jᵀ F̂ + Nᵀ T_p [+ Jᵀ J̄ᵀ G]), Sat being each drive's ±current
   limit after torque → current through the drive parameters
   (:class:`~berthil.drives.DriveSet`); the model's task-space gravity Jᵀ J̄ᵀ G with
   ``gains.task_gravity_feedforward`` (= G − Nᵀ G, also without an inverse);
8. adaptation (12)-(16) (or (4)-(7) with the compensator off): each estimate θ of
   f̂, Â, B̂, K̂ follows θ̇ = −K_α θ + K_β c u(r), K_α = K_α0 + K_α1 ‖Ẋ‖ + K_α2 DZ.

**Reading the paper where its text is garbled.**

* The modified velocity and acceleration (after eq. (3)) are read as the usual
  reference signals of the scheme of [17] (Slotine-Li form): Ẋ*_d = Ẋ_d + Λ e_x and
  Ẍ*_d = Ẍ_d + Λ ė_x, with e_x = X_d − X and r = ė_x + Λ e_x = Ẋ*_d − Ẋ.
* "2k + K̂" in (3) is 2k·I + K̂ with the scalar k [N·s/m].
* (9) uses Nᵀ = I − Jᵀ J̄ᵀ with the model's J̄ (the paper's "preliminary estimate");
  (18) is read the same way (the paper's "Ĵ" there is that J̄).
* (17) with r = 0 and c < 1 has no direction; the sliding term is then 0.
* The forgetting factors K_αi are diagonal per axis and per estimate, i = 1..4 as
  in (16); a diagonal K_α multiplies the estimate from the left (row i of Â, B̂, K̂
  forgets at axis i's rate), as does K_β.
* Sign of F_ext: the paper's sensed force, −(force on the hand); see
  :mod:`berthil.control.reference_model`.

**Additions to the paper** (both keep the compensator's force limit K_f meaningful when
the hand is held far from its path, README "The controller", "Experiments"):

* ``gains.task_gravity_feedforward``: the model's task-space gravity J̄ᵀ G(q) is added
  outside eq. (17)'s blend, and f̂ adapts only what the model misses (payload, model
  error, friction). The paper's f̂ carries the weight itself (eq. (4)); then the
  compensator's c → 0 forgets the arm's weight with the rest of f̂ while the hand is
  held, and F̂'s limit K_f must cover the weight besides the force on the hand. The
  null-space part Nᵀ G stays the posture torque's (``posture.null_space_gravity``).
* ``anti_windup.approach_speed_m_per_s`` = v: Λe → v Λe/‖Λe‖ when ‖Λe‖ > v, in r and
  Ẋ*_d, and Λė → (v/‖Λe‖)(I − u uᵀ) Λė (u = Λe/‖Λe‖, the rate of the bounded vector) in
  Ẍ*_d. The sliding surface r = 0 then means "approach X_d at v at most", as the
  velocity saturation of Khatib's operational-space formulation (1987) does: without
  it r = 0 asks for Λ‖e‖ (2.4 m/s for 3 cm at Λ = 80/s), so eq. (17)'s sliding term
  K_f r/‖r‖ pushes a released hand on at full force past the speed limit. Part of the
  anti-windup measures: off with ``anti_windup.enabled: false``.

**Discretisation of the adaptation.** Each θ̇ = −K_α θ + K_β c u is advanced with the
forgetting term implicit and the drive explicit: θ⁺ = (θ + T K_β c u) / (1 + T K_α).
Stable for any K_α ≥ 0 and period (the forgetting never overshoots, as explicit Euler
does once T K_α > 2 when DZ is large), first-order accurate like the law itself.

**Speed.** The step runs on Python floats with one ``tolist()`` per pinocchio result:
numpy costs about 1 µs per operation on arrays of 3 or 4 elements, more than the
arithmetic. ``tests/control_reference.py`` holds the same equations written plainly in
numpy (the reference the tests compare this step with on random states);
``tools/bench_control.py`` times both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from berthil.config.schema import ControllerConfig, ForgettingConfig
from berthil.control.posture import PostureParams
from berthil.control.reference_model import ReferenceModel
from berthil.drives import DriveSet
from berthil.errors import BerthilError
from berthil.model.arm import SINGULAR_DET_TOL, ArmModel, SingularConfigurationError
from berthil.model.terms import CycleTerms

FloatArray = npt.NDArray[np.float64]


class NonFiniteControlError(BerthilError):
    """The control law produced a torque that is NaN or infinite.

    Nothing of that cycle may reach the drives; the loop stops the arm.

    Attributes:
        torque_n_m: the offending joint torques [N·m] (before the current limit).
        inputs: the cycle's inputs by name (q, v, X_r, Ẋ_r, Ẍ_r, F_ext), for the log.
    """

    def __init__(self, torque_n_m: Sequence[float], inputs: dict[str, list[float]]) -> None:
        self.torque_n_m = list(torque_n_m)
        self.inputs = inputs
        bad = [k for k, v in inputs.items() if not all(math.isfinite(x) for x in v)]
        cause = f"non-finite input(s): {', '.join(bad)}" if bad else "the estimates or the model"
        super().__init__(
            f"control law produced a non-finite joint torque {self.torque_n_m} N·m ({cause})"
        )


def _forgetting(config: ForgettingConfig, period_s: float) -> tuple[tuple[float, ...], ...]:
    """(1 + T K_α0, T K_α1, T K_α2) per axis: the implicit step divides by 1 + T K_α."""
    return (
        tuple(1.0 + period_s * x for x in config.k_alpha0_per_s),
        tuple(period_s * x for x in config.k_alpha1_per_m),
        tuple(period_s * x for x in config.k_alpha2_per_n_s),
    )


class ComplianceController:
    """The paper's adaptive compliance controller with anti-windup and posture control.

    Args:
        model: the arm model (the controller's own copy of the MJCF).
        drives: drive parameters, model joint order (torque → current, current limits).
        config: the ``controller`` section.
        period_s: control period T [s].

    Not thread-safe (owns pinocchio scratch data). Call :meth:`reset` with the start
    pose before the first :meth:`step`.

    After each step these attributes describe the cycle (lists of floats, base frame,
    fresh lists every cycle): ``x_m`` X, ``xdot_m_per_s`` Ẋ, ``x_d_m`` X_d,
    ``xd_d_m_per_s`` Ẋ_d, ``error_m`` e = X_d − X, ``force_n`` F of eq. (3),
    ``force_applied_n`` F̂ of eq. (17), ``torque_n_m`` T of eq. (18) (after Sat),
    ``current_ma`` the command; floats ``c`` (eq. (11)) and ``dz_n`` (eq. (10)); and
    ``saturated``, whether Sat clipped any drive.
    """

    def __init__(
        self, model: ArmModel, drives: DriveSet, config: ControllerConfig, period_s: float
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"control period must be a positive number of seconds, got {period_s}")
        drives.check_joint_names(model.joint_names, "drive parameters")
        self.config = config
        self.period_s = float(period_s)
        self._model = model
        self._terms = CycleTerms(model)
        self._observed: FloatArray | None = None
        self.reference = ReferenceModel.from_config(config.reference, period_s)
        g = config.gains
        t = self.period_s
        self._lam = tuple(g.lambda_per_s)
        self._two_k = 2.0 * g.k_n_s_per_m
        self._tkb_f = tuple(t * x for x in g.k_beta_f_n_per_m)
        self._tkb_a = tuple(t * x for x in g.k_beta_a_kg_s2_per_m2)
        self._tkb_b = tuple(t * x for x in g.k_beta_b_kg_per_m2)
        self._tkb_k = tuple(t * x for x in g.k_beta_k_kg_per_m2)
        self._fg = tuple(
            _forgetting(f, t)
            for f in (g.forgetting_f, g.forgetting_a, g.forgetting_b, g.forgetting_k)
        )
        # (1 + T K_α0, T K_α1, T K_α2) when every estimate and axis has the same: then the
        # implicit step's twelve divisors are one (the same floats, computed once)
        triples = {(o, sp, dk) for fg in self._fg for o, sp, dk in zip(*fg, strict=True)}
        self._fg_uniform = triples.pop() if len(triples) == 1 else None
        aw = config.anti_windup
        self._aw = aw.enabled
        self._v_cap = aw.approach_speed_m_per_s if aw.enabled else None
        self._g_task = config.gains.task_gravity_feedforward
        self._k_f = aw.k_f_n
        self._kf2_delta = aw.k_f_n * aw.k_f_n * aw.delta  # K_f² δ and K_f δ of eq. (11)
        self._kf_delta = aw.k_f_n * aw.delta
        self.posture = PostureParams.from_config(
            config.posture, model.lower_limits_rad, model.upper_limits_rad
        )
        p = self.posture
        self._p_on = p.enabled
        self._p_neg_gain2 = -(2.0 * p.effort_gain_rad)  # −g_U ∇U_p = −2 g_U (∂G/∂q)ᵀ K_m⁻¹ G
        self._p_inv_km = tuple(1.0 / x for x in p.activation_n_m)
        self._p_d = p.damping_n_m_s_per_rad
        # G inside the projection: + Nᵀ G for the posture, − Nᵀ G for Jᵀ J̄ᵀ G = G − Nᵀ G
        self._ns_g = float(p.enabled and p.null_space_gravity) - float(self._g_task)
        self._p_klim = p.limit_stiffness_n_m_per_rad
        self._p_hi = tuple(u - p.limit_band_rad for u in p.upper_rad)
        self._p_lo = tuple(lo + p.limit_band_rad for lo in p.lower_rad)
        self._nm_per_ma = tuple(float(x) for x in drives.torque_per_current_n_m_per_ma)
        self._limit_ma = tuple(float(x) for x in drives.current_limit_ma)
        self._initial = g.initial_estimates
        # Adaptive estimates: f̂ [N] (3,), Â [kg], B̂ and K̂ [N·s/m] as rows of 3.
        self.f_hat: list[float] = [0.0] * 3
        self.a_hat: list[list[float]] = [[0.0] * 3 for _ in range(3)]
        self.b_hat: list[list[float]] = [[0.0] * 3 for _ in range(3)]
        self.k_hat: list[list[float]] = [[0.0] * 3 for _ in range(3)]
        self.x_m: list[float] = [0.0] * 3
        self.xdot_m_per_s: list[float] = [0.0] * 3
        self.x_d_m: list[float] = [0.0] * 3
        self.xd_d_m_per_s: list[float] = [0.0] * 3
        self.error_m: list[float] = [0.0] * 3
        self.force_n: list[float] = [0.0] * 3
        self.force_applied_n: list[float] = [0.0] * 3
        self.torque_n_m: list[float] = [0.0] * 4
        self.current_ma: list[float] = [0.0] * 4
        self.c = 1.0
        self.dz_n = 0.0
        self.saturated = False

    # ------------------------------------------------------------------ set-up

    @classmethod
    def from_config(
        cls, model: ArmModel, drives: DriveSet, config: ControllerConfig, control_rate_hz: float
    ) -> ComplianceController:
        """Controller for the control rate of ``bus.control_rate_hz``."""
        return cls(model, drives, config, 1.0 / control_rate_hz)

    def reset(self, q_rad: npt.ArrayLike) -> None:
        """Start afresh at the start pose ``q_rad`` (4,) [rad]: X_d = X_r, estimates initial.

        ``gains.initial_estimates``: ``model`` starts Â at the model's
        A = (J M⁻¹ Jᵀ)⁻¹ and f̂ at the model's task-space gravity J̄ᵀ G, or at 0 when
        that is fed forward (``gains.task_gravity_feedforward``: f̂ adapts only what the
        model misses); the adaptation starts from the model instead of from nothing (no
        sag while f̂ builds up); B̂ = K̂ = 0. ``zero`` starts all four at 0.

        Raises:
            SingularConfigurationError: the start pose is singular (``model`` start).
        """
        self.reference.reset()
        self.b_hat = [[0.0] * 3 for _ in range(3)]
        self.k_hat = [[0.0] * 3 for _ in range(3)]
        if self._initial == "model":
            q = np.asarray(q_rad, dtype=np.float64)
            a = self._model.cartesian_inertia(q)
            jbar = self._model.dynamically_consistent_inverse(q)
            self.f_hat = [0.0] * 3 if self._g_task else (jbar.T @ self._model.gravity(q)).tolist()
            self.a_hat = a.tolist()
        else:
            self.f_hat = [0.0] * 3
            self.a_hat = [[0.0] * 3 for _ in range(3)]
        self.c = 1.0
        self.dz_n = 0.0
        self.saturated = False

    # ------------------------------------------------------------------ the cycle

    @property
    def terms(self) -> CycleTerms:
        """The model terms of the last :meth:`observe` or :meth:`step` (read only)."""
        return self._terms

    def observe(self, q_rad: FloatArray) -> CycleTerms:
        """Evaluate the model at ``q_rad`` (4,) [rad] ahead of :meth:`step`, for the state
        estimate of the same cycle (J, M, G); the next :meth:`step`, given the same array
        object, does not evaluate them again (any other call does)."""
        self._terms.update(q_rad)
        self._observed = q_rad
        return self._terms

    def step(
        self,
        q_rad: FloatArray,
        v_rad_per_s: FloatArray,
        x_r: Sequence[float],
        xd_r: Sequence[float],
        xdd_r: Sequence[float],
        f_ext_paper_n: Sequence[float],
    ) -> list[float]:
        """All the math of one control cycle; returns the current commands [mA] (4 floats).

        Args:
            q_rad: measured joint angles, float64 array (4,) [rad].
            v_rad_per_s: measured joint velocities (4,) [rad/s].
            x_r, xd_r, xdd_r: reference X_r [m], Ẋ_r [m/s], Ẍ_r [m/s²] at this cycle,
                base frame, 3 floats each.
            f_ext_paper_n: the estimated external force, paper's sign: −(force on the
                hand) [N], base frame, 3 floats.

        Raises:
            SingularConfigurationError: J has lost rank at q (elbow straight), so the
                null-space projector of eq. (9) does not exist (posture torque on).
            NonFiniteControlError: the torque came out NaN or infinite; nothing of this
                cycle is returned or kept as ``current_ma``.
        """
        terms = self._terms
        if self._observed is not q_rad:  # observe(q_rad) evaluated them for this cycle
            terms.update(q_rad)
        self._observed = None
        (j00, j01, j02, j03), (j10, j11, j12, j13), (j20, j21, j22, j23) = terms.jac
        q0, q1, q2, q3 = terms.q_list  # q_rad, evaluated above or by observe
        v0, v1, v2, v3 = (
            v_rad_per_s.tolist() if isinstance(v_rad_per_s, np.ndarray) else v_rad_per_s
        )
        if isinstance(f_ext_paper_n, np.ndarray):
            f_ext_paper_n = f_ext_paper_n.tolist()
        fe0, fe1, fe2 = f_ext_paper_n
        x0, x1, x2 = x = terms.x
        xd0 = j00 * v0 + j01 * v1 + j02 * v2 + j03 * v3  # Ẋ = J q̇
        xd1 = j10 * v0 + j11 * v1 + j12 * v2 + j13 * v3
        xd2 = j20 * v0 + j21 * v1 + j22 * v2 + j23 * v3

        # eq. (8): the compliant demand.
        x_d, xd_d, xdd_d = self.reference.advance(x_r, xd_r, xdd_r, f_ext_paper_n)
        (d0, d1, d2), (dd0, dd1, dd2), (ddd0, ddd1, ddd2) = x_d, xd_d, xdd_d

        # Errors, filtered error r and the modified demand (after eq. (3)).
        l0, l1, l2 = self._lam
        e0, e1, e2 = d0 - x0, d1 - x1, d2 - x2
        ed0, ed1, ed2 = dd0 - xd0, dd1 - xd1, dd2 - xd2
        le0, le1, le2 = l0 * e0, l1 * e1, l2 * e2  # Λe
        la0, la1, la2 = l0 * ed0, l1 * ed1, l2 * ed2  # Λė
        cap = self._v_cap
        if cap is not None:
            nn = le0 * le0 + le1 * le1 + le2 * le2
            if nn > cap * cap:  # approach-speed bound (module doc): ‖Λe‖ → v
                nle = math.sqrt(nn)
                sc = cap / nle
                u0, u1, u2 = le0 / nle, le1 / nle, le2 / nle
                ul = u0 * la0 + u1 * la1 + u2 * la2
                la0, la1, la2 = sc * (la0 - u0 * ul), sc * (la1 - u1 * ul), sc * (la2 - u2 * ul)
                le0, le1, le2 = sc * le0, sc * le1, sc * le2
        r0, r1, r2 = ed0 + le0, ed1 + le1, ed2 + le2
        vs0, vs1, vs2 = dd0 + le0, dd1 + le1, dd2 + le2  # Ẋ*_d
        as0, as1, as2 = ddd0 + la0, ddd1 + la1, ddd2 + la2  # Ẍ*_d

        # eq. (3): F = Â Ẍ*_d + B̂ Ẋ*_d + f̂ + F_ext + (2k + K̂) r.
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self.a_hat
        (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = self.b_hat
        (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = self.k_hat
        fh0, fh1, fh2 = self.f_hat
        tk = self._two_k
        f0 = (
            a00 * as0 + a01 * as1 + a02 * as2 + b00 * vs0 + b01 * vs1 + b02 * vs2
            + fh0 + fe0 + (tk + k00) * r0 + k01 * r1 + k02 * r2
        )  # fmt: skip
        f1 = (
            a10 * as0 + a11 * as1 + a12 * as2 + b10 * vs0 + b11 * vs1 + b12 * vs2
            + fh1 + fe1 + k10 * r0 + (tk + k11) * r1 + k12 * r2
        )  # fmt: skip
        f2 = (
            a20 * as0 + a21 * as1 + a22 * as2 + b20 * vs0 + b21 * vs1 + b22 * vs2
            + fh2 + fe2 + k20 * r0 + k21 * r1 + (tk + k22) * r2
        )  # fmt: skip

        # eqs. (10), (11), (17): dead zone, scheduling element, blended force.
        norm_f = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        if self._aw:
            k_f = self._k_f
            dz = norm_f - k_f if norm_f > k_f else 0.0  # eq. (10)
            c = self._kf2_delta / ((k_f + dz) * (self._kf_delta + dz))  # eq. (11)
            if c == 1.0:  # ‖F‖ within K_f (most cycles): F̂ = F
                fa0, fa1, fa2 = f0, f1, f2
            else:
                fa0, fa1, fa2 = c * f0, c * f1, c * f2  # eq. (17)
                norm_r = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                if norm_r > 0.0:
                    s = (1.0 - c) * k_f / norm_r
                    fa0, fa1, fa2 = fa0 + s * r0, fa1 + s * r1, fa2 + s * r2
        else:
            dz = norm_f - self._k_f if norm_f > self._k_f else 0.0  # reported only
            c = 1.0
            fa0, fa1, fa2 = f0, f1, f2

        # Posture torque T_p and its null-space projection, eq. (9); the task-space gravity.
        if self._p_on or self._g_task:
            g0, g1, g2, g3 = terms.g
            if not self._p_on:
                tp0 = tp1 = tp2 = tp3 = 0.0
            else:
                ik0, ik1, ik2, ik3 = self._p_inv_km
                w0, w1, w2, w3 = g0 * ik0, g1 * ik1, g2 * ik2, g3 * ik3  # K_m⁻¹ G
                (h00, h01, h02, h03), (h10, h11, h12, h13), (h20, h21, h22, h23), (
                    h30, h31, h32, h33
                ) = terms.dg  # fmt: skip
                ngu, dmp, kl = self._p_neg_gain2, self._p_d, self._p_klim
                lo0, lo1, lo2, lo3 = self._p_lo
                hi0, hi1, hi2, hi3 = self._p_hi
                # −g_U ∇U_p, ∇U_p = 2 (∂G/∂q)ᵀ K_m⁻¹ G; −k_lim ∇B; −D q̇.
                tp0 = ngu * (h00 * w0 + h10 * w1 + h20 * w2 + h30 * w3) - dmp * v0
                tp1 = ngu * (h01 * w0 + h11 * w1 + h21 * w2 + h31 * w3) - dmp * v1
                tp2 = ngu * (h02 * w0 + h12 * w1 + h22 * w2 + h32 * w3) - dmp * v2
                tp3 = ngu * (h03 * w0 + h13 * w1 + h23 * w2 + h33 * w3) - dmp * v3
                if q0 > hi0:
                    tp0 -= kl * (q0 - hi0)
                elif q0 < lo0:
                    tp0 += kl * (lo0 - q0)
                if q1 > hi1:
                    tp1 -= kl * (q1 - hi1)
                elif q1 < lo1:
                    tp1 += kl * (lo1 - q1)
                if q2 > hi2:
                    tp2 -= kl * (q2 - hi2)
                elif q2 < lo2:
                    tp2 += kl * (lo2 - q2)
                if q3 > hi3:
                    tp3 -= kl * (q3 - hi3)
                elif q3 < lo3:
                    tp3 += kl * (lo3 - q3)
            nsg = self._ns_g  # Nᵀ (T_p ± G), see __init__
            if nsg != 0.0:
                tp0, tp1, tp2, tp3 = tp0 + nsg * g0, tp1 + nsg * g1, tp2 + nsg * g2, tp3 + nsg * g3
            # eq. (9), Nᵀ = I − Jᵀ J̄ᵀ. J (3×4) has a one-dimensional null space spanned
            # by n, n_j = (−1)^j det(J without column j); N = I − J̄ J projects onto it
            # along range(M⁻¹ Jᵀ), so N = n nᵀ M / (nᵀ M n) and Nᵀ T_p = M n (nᵀ T_p)/(nᵀ M n).
            p01 = j10 * j21 - j11 * j20  # 2×2 minors of J's rows 1 and 2
            p02 = j10 * j22 - j12 * j20
            p03 = j10 * j23 - j13 * j20
            p12 = j11 * j22 - j12 * j21
            p13 = j11 * j23 - j13 * j21
            p23 = j12 * j23 - j13 * j22
            n0 = j01 * p23 - j02 * p13 + j03 * p12
            n1 = -(j00 * p23 - j02 * p03 + j03 * p02)
            n2 = j00 * p13 - j01 * p03 + j03 * p01
            n3 = -(j00 * p12 - j01 * p02 + j02 * p01)
            # ‖n‖² = det(J Jᵀ) (Cauchy-Binet): J has lost rank when it is tiny.
            tr = (
                j00 * j00 + j01 * j01 + j02 * j02 + j03 * j03
                + j10 * j10 + j11 * j11 + j12 * j12 + j13 * j13
                + j20 * j20 + j21 * j21 + j22 * j22 + j23 * j23
            )  # fmt: skip
            nn = n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3
            if not nn > SINGULAR_DET_TOL * tr * tr * tr:
                raise self._singular(q_rad)
            (m00, m01, m02, m03), (_, m11, m12, m13), (_, _, m22, m23), (_, _, _, m33) = terms.mass
            mn0 = m00 * n0 + m01 * n1 + m02 * n2 + m03 * n3
            mn1 = m01 * n0 + m11 * n1 + m12 * n2 + m13 * n3
            mn2 = m02 * n0 + m12 * n1 + m22 * n2 + m23 * n3
            mn3 = m03 * n0 + m13 * n1 + m23 * n2 + m33 * n3
            s = (n0 * tp0 + n1 * tp1 + n2 * tp2 + n3 * tp3) / (
                n0 * mn0 + n1 * mn1 + n2 * mn2 + n3 * mn3
            )
            # eq. (18) argument: Jᵀ F̂ + Nᵀ T_p (+ Jᵀ J̄ᵀ G = G − Nᵀ G).
            t0 = j00 * fa0 + j10 * fa1 + j20 * fa2 + s * mn0
            t1 = j01 * fa0 + j11 * fa1 + j21 * fa2 + s * mn1
            t2 = j02 * fa0 + j12 * fa1 + j22 * fa2 + s * mn2
            t3 = j03 * fa0 + j13 * fa1 + j23 * fa2 + s * mn3
            if self._g_task:
                t0, t1, t2, t3 = t0 + g0, t1 + g1, t2 + g2, t3 + g3
        else:
            t0 = j00 * fa0 + j10 * fa1 + j20 * fa2  # T = Jᵀ F̂
            t1 = j01 * fa0 + j11 * fa1 + j21 * fa2
            t2 = j02 * fa0 + j12 * fa1 + j22 * fa2
            t3 = j03 * fa0 + j13 * fa1 + j23 * fa2

        if not math.isfinite(t0 + t1 + t2 + t3):  # NaN or ±inf anywhere
            raise NonFiniteControlError(
                [t0, t1, t2, t3],
                {
                    "q_rad": [q0, q1, q2, q3],
                    "v_rad_per_s": [v0, v1, v2, v3],
                    "x_r": list(x_r),
                    "xd_r": list(xd_r),
                    "xdd_r": list(xdd_r),
                    "f_ext_paper_n": [fe0, fe1, fe2],
                },
            )

        # eq. (18): Sat at each drive's current limit, torque → current.
        k0, k1, k2, k3 = self._nm_per_ma
        lim0, lim1, lim2, lim3 = self._limit_ma
        i0, i1, i2, i3 = t0 / k0, t1 / k1, t2 / k2, t3 / k3
        sat = False
        if i0 > lim0 or i0 < -lim0:
            i0 = lim0 if i0 > 0.0 else -lim0
            sat = True
        if i1 > lim1 or i1 < -lim1:
            i1 = lim1 if i1 > 0.0 else -lim1
            sat = True
        if i2 > lim2 or i2 < -lim2:
            i2 = lim2 if i2 > 0.0 else -lim2
            sat = True
        if i3 > lim3 or i3 < -lim3:
            i3 = lim3 if i3 > 0.0 else -lim3
            sat = True

        # eqs. (12)-(16) (with the compensator) or (4)-(7): θ⁺ = (θ + T K_β c u) / (1 + T K_α),
        # K_α = K_α0 + K_α1 ‖Ẋ‖ + K_α2 DZ per axis (row) and per estimate.
        speed = math.sqrt(xd0 * xd0 + xd1 * xd1 + xd2 * xd2)
        dza = dz if self._aw else 0.0
        if c == 1.0:  # c r = r
            cr0, cr1, cr2 = r0, r1, r2
        else:
            cr0, cr1, cr2 = c * r0, c * r1, c * r2
        uniform = self._fg_uniform
        if uniform is not None:  # one K_α for every estimate and axis (the default)
            o, sp, dk = uniform
            df0 = df1 = df2 = o + sp * speed + dk * dza
            n = 1.0 / df0
            na0 = na1 = na2 = nb0 = nb1 = nb2 = nk0 = nk1 = nk2 = n
        else:
            (o0, o1, o2), (sp0, sp1, sp2), (dk0, dk1, dk2) = self._fg[0]
            df0 = o0 + sp0 * speed + dk0 * dza
            df1 = o1 + sp1 * speed + dk1 * dza
            df2 = o2 + sp2 * speed + dk2 * dza
            (o0, o1, o2), (sp0, sp1, sp2), (dk0, dk1, dk2) = self._fg[1]
            na0 = 1.0 / (o0 + sp0 * speed + dk0 * dza)
            na1 = 1.0 / (o1 + sp1 * speed + dk1 * dza)
            na2 = 1.0 / (o2 + sp2 * speed + dk2 * dza)
            (o0, o1, o2), (sp0, sp1, sp2), (dk0, dk1, dk2) = self._fg[2]
            nb0 = 1.0 / (o0 + sp0 * speed + dk0 * dza)
            nb1 = 1.0 / (o1 + sp1 * speed + dk1 * dza)
            nb2 = 1.0 / (o2 + sp2 * speed + dk2 * dza)
            (o0, o1, o2), (sp0, sp1, sp2), (dk0, dk1, dk2) = self._fg[3]
            nk0 = 1.0 / (o0 + sp0 * speed + dk0 * dza)
            nk1 = 1.0 / (o1 + sp1 * speed + dk1 * dza)
            nk2 = 1.0 / (o2 + sp2 * speed + dk2 * dza)
        # f̂, eq. (12): K_β1 c r
        p0, p1, p2 = self._tkb_f
        self.f_hat = [(fh0 + p0 * cr0) / df0, (fh1 + p1 * cr1) / df1, (fh2 + p2 * cr2) / df2]
        # Â, eq. (13): K_β2 c r (Ẍ*_d)ᵀ
        p0, p1, p2 = self._tkb_a
        w0, w1, w2 = p0 * cr0, p1 * cr1, p2 * cr2
        self.a_hat = [
            [(a00 + w0 * as0) * na0, (a01 + w0 * as1) * na0, (a02 + w0 * as2) * na0],
            [(a10 + w1 * as0) * na1, (a11 + w1 * as1) * na1, (a12 + w1 * as2) * na1],
            [(a20 + w2 * as0) * na2, (a21 + w2 * as1) * na2, (a22 + w2 * as2) * na2],
        ]
        # B̂, eq. (14): K_β3 c r (Ẋ*_d)ᵀ
        p0, p1, p2 = self._tkb_b
        w0, w1, w2 = p0 * cr0, p1 * cr1, p2 * cr2
        self.b_hat = [
            [(b00 + w0 * vs0) * nb0, (b01 + w0 * vs1) * nb0, (b02 + w0 * vs2) * nb0],
            [(b10 + w1 * vs0) * nb1, (b11 + w1 * vs1) * nb1, (b12 + w1 * vs2) * nb1],
            [(b20 + w2 * vs0) * nb2, (b21 + w2 * vs1) * nb2, (b22 + w2 * vs2) * nb2],
        ]
        # K̂, eq. (15): K_β4 c r rᵀ
        p0, p1, p2 = self._tkb_k
        w0, w1, w2 = p0 * cr0, p1 * cr1, p2 * cr2
        self.k_hat = [
            [(k00 + w0 * r0) * nk0, (k01 + w0 * r1) * nk0, (k02 + w0 * r2) * nk0],
            [(k10 + w1 * r0) * nk1, (k11 + w1 * r1) * nk1, (k12 + w1 * r2) * nk1],
            [(k20 + w2 * r0) * nk2, (k21 + w2 * r1) * nk2, (k22 + w2 * r2) * nk2],
        ]

        self.x_m = x
        self.xdot_m_per_s = [xd0, xd1, xd2]
        self.x_d_m = x_d
        self.xd_d_m_per_s = xd_d
        self.error_m = [e0, e1, e2]
        self.force_n = [f0, f1, f2]
        self.force_applied_n = [fa0, fa1, fa2]
        self.torque_n_m = [i0 * k0, i1 * k1, i2 * k2, i3 * k3]
        self.c = c
        self.dz_n = dz
        self.saturated = sat
        current = [i0, i1, i2, i3]
        self.current_ma = current
        return current

    def _singular(self, q_rad: FloatArray) -> SingularConfigurationError:
        """The error for a pose where J has lost rank, with det(J M⁻¹ Jᵀ) there."""
        q = np.array(q_rad, dtype=np.float64)
        jac = self._model.jacobian_position(q)
        det = float(np.linalg.det(jac @ np.linalg.solve(self._model.mass_matrix(q), jac.T)))
        return SingularConfigurationError(q, det)

    # ------------------------------------------------------------------ read-outs

    def estimates(self) -> dict[str, FloatArray]:
        """Copies of f̂ (3,) [N], Â (3, 3) [kg], B̂ and K̂ (3, 3) [N·s/m]."""
        return {
            "f_hat": np.array(self.f_hat),
            "a_hat": np.array(self.a_hat),
            "b_hat": np.array(self.b_hat),
            "k_hat": np.array(self.k_hat),
        }
