"""The loop's state estimate: feedback → q, q̇ and the sensed F_ext the law may use.

Per cycle, from one :class:`~berthil.driver.types.FeedbackSet`:

* q [rad], q̇ [rad/s]: the drives' encoder and velocity values as they are;
* T_meas, T_G, T_ext and the raw F_ext: :class:`~berthil.calibration.ExternalForceEstimator`
  (calibrated bridges, φ W(q) of eq. (19), dead zone, the paper's SVD inverse of J);
* the link's own dynamics, subtracted with gravity before the dead zone
  (``controller.estimate.compensate_link_dynamics``): ``(M(q) − I_a) q̈ + V(q, q̇) q̇`` from
  the model, q̈ the drives' velocity differenced and low-passed
  (``acceleration_cutoff_hz``);
* F_ext for eqs. (3) and (8): the raw estimate through a first-order low-pass
  (``controller.estimate.f_ext_cutoff_hz``, exact discretisation).

**Why the low-pass.** The gauges measure the link side, ``M_link q̈ + C q̇ + G − Jᵀ F_hand``,
so T_ext also holds the arm's own inertial torques. Through the ``+F_ext`` term of eq. (3)
those feed the commanded force straight back: at high frequency the law cancels most of
the arm's inertia, the loop gain rises and the arm oscillates into saturation (measured:
10 mm RMS and 17 % of the cycles saturated on the Fig. 4 circle without the filter,
1.8 mm and none with 5 Hz). The reference model (8) is itself a low-pass of F_ext, so the
compliance is not changed below the cutoff.

**Why the dynamics compensation.** The paper neglects the body's dynamic torques at low
speed (section IV.A), but on the Fig. 4 circle the link's inertial force is ~0.2 N
(3 kg of Cartesian inertia at 0.05 m/s²): with K_s = 10 N/m that alone moves X_d by
several mm (measured: 4.0 mm RMS of X − X_r, against 0.5 mm with the compensation; the
F_ext error falls from 0.19 N to 0.08 N RMS). The rotor armature I_a is on the drive
side of the gauges, so it is left out of M.

Sign: ``f_ext_n`` is the paper's F_ext = −(force on the hand) (see
:mod:`berthil.control.reference_model`).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from berthil.calibration.external import ExternalForceEstimator, unexplained_torque
from berthil.driver.types import FeedbackSet
from berthil.model import ArmModel, CycleTerms

FloatArray = npt.NDArray[np.float64]


class StateEstimator:
    """q, q̇ and the filtered F_ext of one cycle (attributes, refreshed by :meth:`update`).

    Args:
        force: the calibrated external-force estimator.
        model: the arm model (J for the force estimate; M, V for the dynamics).
        f_ext_cutoff_hz: low-pass cutoff [Hz]; 0 passes the raw estimate.
        period_s: control period [s].
        compensate_link_dynamics: subtract the link's inertial and Coriolis torques.
        acceleration_cutoff_hz: low-pass of the differenced velocity [Hz] (> 0).

    Attributes after :meth:`update` (base frame, joint order; lists are fresh each cycle):
        q_rad, v_rad_s: the feedback's float64 arrays (4,) [rad], [rad/s].
        f_ext_raw_n: the unfiltered F_ext [N], 3 floats.
        f_ext_n: the filtered F_ext the law uses [N], 3 floats.
        torque_measured_n_m, torque_gravity_n_m, torque_external_n_m: 4 floats each [N·m].
        unexplained_torque_n_m: ‖T_ext − Jᵀ F_ext‖ [N·m] (computed when read).

    Scalar Python on the model terms of the cycle (:class:`~berthil.model.CycleTerms`,
    shared with the law): one pinocchio call of its own (``rnea``), no numpy arithmetic.
    """

    def __init__(
        self,
        force: ExternalForceEstimator,
        model: ArmModel,
        f_ext_cutoff_hz: float,
        period_s: float,
        *,
        compensate_link_dynamics: bool = True,
        acceleration_cutoff_hz: float = 20.0,
    ) -> None:
        if not (f_ext_cutoff_hz >= 0.0 and period_s > 0.0 and acceleration_cutoff_hz > 0.0):
            raise ValueError(
                "need f_ext_cutoff_hz >= 0, acceleration_cutoff_hz > 0 and period_s > 0, got"
                f" {f_ext_cutoff_hz}, {acceleration_cutoff_hz}, {period_s}"
            )
        self.force = force
        self.model = model
        self.period_s = float(period_s)
        self.compensate_link_dynamics = compensate_link_dynamics
        self._beta = 1.0 - math.exp(-2.0 * math.pi * acceleration_cutoff_hz * period_s)
        self._armature = [float(x) for x in model.pinocchio_model.armature]
        self._terms = CycleTerms(model)
        self._v_prev: list[float] | None = None
        self.qdd_rad_s2: list[float] = [0.0] * 4
        """The low-passed joint acceleration [rad/s²], 4 floats."""
        self.torque_dynamics_n_m: list[float] = [0.0] * 4
        """The link's dynamic torques subtracted [N·m], 4 floats (zero when not compensated)."""
        self._alpha = (
            1.0 - math.exp(-2.0 * math.pi * f_ext_cutoff_hz * period_s)
            if f_ext_cutoff_hz > 0.0
            else 1.0
        )
        self.q_rad: FloatArray = np.zeros(4)
        self.v_rad_s: FloatArray = np.zeros(4)
        self.f_ext_raw_n: list[float] = [0.0, 0.0, 0.0]
        self.f_ext_n: list[float] = [0.0, 0.0, 0.0]
        self.torque_measured_n_m: list[float] = [0.0] * 4
        self.torque_gravity_n_m: list[float] = [0.0] * 4
        self.torque_external_n_m: list[float] = [0.0] * 4
        self._jac: list[list[float]] = [[0.0] * 4 for _ in range(3)]

    @property
    def unexplained_torque_n_m(self) -> float:
        """‖T_ext − Jᵀ F_ext‖ of the last update (raw F_ext) [N·m]: what no force at the
        hand explains (contact elsewhere, model error)."""
        return unexplained_torque(self._jac, self.torque_external_n_m, self.f_ext_raw_n)

    def reset(self) -> None:
        """Filters back to rest: F_ext 0 N, q̈ 0 (the start of a run)."""
        self.f_ext_n = [0.0, 0.0, 0.0]
        self.qdd_rad_s2 = [0.0] * 4
        self._v_prev = None

    def update(self, fb: FeedbackSet, terms: CycleTerms | None = None) -> None:
        """Estimate from this cycle's feedback (``fb.ok`` or held values alike).

        Args:
            fb: the cycle's feedback.
            terms: the model terms already evaluated at ``fb.q_rad`` this cycle
                (:meth:`ComplianceController.observe`); None: evaluated here.
        """
        q, v = fb.q_rad, fb.v_rad_s
        if terms is None or terms.q is not q:
            terms = self._terms
            terms.update(q)  # always: a caller may refill one array in place each cycle
        known = None
        if self.compensate_link_dynamics:
            qdd = self.qdd_rad_s2
            a0, a1, a2, a3 = qdd
            vl = v.tolist()
            prev = self._v_prev
            if prev is not None:
                b, t = self._beta, self.period_s
                p0, p1, p2, p3 = prev
                w0, w1, w2, w3 = vl
                a0 += b * ((w0 - p0) / t - a0)
                a1 += b * ((w1 - p1) / t - a1)
                a2 += b * ((w2 - p2) / t - a2)
                a3 += b * ((w3 - p3) / t - a3)
                qdd = self.qdd_rad_s2 = [a0, a1, a2, a3]
            self._v_prev = vl
            # (M − I_a) q̈ + V q̇ = rnea(q, q̇, q̈) − G − I_a q̈
            t0, t1, t2, t3 = terms.inverse_dynamics(v, np.array(qdd))
            g0, g1, g2, g3 = terms.g
            i0, i1, i2, i3 = self._armature
            known = self.torque_dynamics_n_m = [
                t0 - g0 - i0 * a0, t1 - g1 - i1 * a1, t2 - g2 - i2 * a2, t3 - g3 - i3 * a3,
            ]  # fmt: skip
        jac = terms.jac
        t_meas, t_g, t_ext, raw, _ = self.force.estimate_list(
            terms.q_list, fb.bridge_counts_list, jac, known
        )
        r0, r1, r2 = raw
        f0, f1, f2 = self.f_ext_n
        a = self._alpha
        self.f_ext_n = [f0 + a * (r0 - f0), f1 + a * (r1 - f1), f2 + a * (r2 - f2)]
        self.q_rad = q
        self.v_rad_s = v
        self.f_ext_raw_n = raw
        self.torque_measured_n_m = t_meas
        self.torque_gravity_n_m = t_g
        self.torque_external_n_m = t_ext
        self._jac = jac
