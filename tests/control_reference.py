"""A straightforward numpy/pinocchio implementation of the control law, eqs. (3)-(18).

The same equations, in the same order and with the same discretisation, as
:class:`berthil.control.law.ComplianceController`, written the way one would first write
them: one :class:`~berthil.model.ArmModel` call per model term, ``numpy.linalg`` for
the inverses, numpy arrays for every vector. It is the reference the fast step is tested
against on seeded random states (``tests/test_control_law.py``) and timed against
(``tools/bench_control.py``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from berthil.config.schema import ControllerConfig
from berthil.control.antiwindup import bounded_approach, dead_zone, scheduling
from berthil.control.posture import PostureParams, posture_torque
from berthil.control.reference_model import discretise_axis
from berthil.drives import DriveSet
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]


class ReferenceController:
    """eqs. (3)-(18) in plain numpy; same constructor, ``reset`` and ``step`` as the fast one."""

    def __init__(
        self, model: ArmModel, drives: DriveSet, config: ControllerConfig, period_s: float
    ) -> None:
        self.model = model
        self.config = config
        self.period_s = period_s
        ref = config.reference
        axes = [
            discretise_axis(m, c, k, period_s)
            for m, c, k in zip(
                ref.mass_kg, ref.damping_n_s_per_m, ref.stiffness_n_per_m, strict=True
            )
        ]
        self.phi = [np.array([[a[0], a[1]], [a[2], a[3]]]) for a in axes]
        self.gamma = [np.array([a[4], a[5]]) for a in axes]
        self.m_s = np.array(ref.mass_kg)
        self.c_s = np.array(ref.damping_n_s_per_m)
        self.k_s = np.array(ref.stiffness_n_per_m)
        g = config.gains
        self.lam = np.diag(g.lambda_per_s)
        self.k = g.k_n_s_per_m
        self.k_beta = {
            "f": np.diag(g.k_beta_f_n_per_m),
            "a": np.diag(g.k_beta_a_kg_s2_per_m2),
            "b": np.diag(g.k_beta_b_kg_per_m2),
            "k": np.diag(g.k_beta_k_kg_per_m2),
        }
        self.forgetting = {
            "f": g.forgetting_f,
            "a": g.forgetting_a,
            "b": g.forgetting_b,
            "k": g.forgetting_k,
        }
        self.posture = PostureParams.from_config(
            config.posture, model.lower_limits_rad, model.upper_limits_rad
        )
        self.torque_per_current = drives.torque_per_current_n_m_per_ma
        self.current_limit = drives.current_limit_ma
        self.est: dict[str, FloatArray] = {}
        self.dev = np.zeros((3, 2))

    def reset(self, q_rad: FloatArray) -> None:
        self.dev = np.zeros((3, 2))
        self.est = {"f": np.zeros(3), "a": np.zeros((3, 3)), "b": np.zeros((3, 3))}
        self.est["k"] = np.zeros((3, 3))
        if self.config.gains.initial_estimates == "model":
            m = self.model
            if not self.config.gains.task_gravity_feedforward:
                self.est["f"] = m.dynamically_consistent_inverse(q_rad).T @ m.gravity(q_rad)
            self.est["a"] = m.cartesian_inertia(q_rad)

    def step(
        self,
        q_rad: FloatArray,
        v_rad_per_s: FloatArray,
        x_r: FloatArray,
        xd_r: FloatArray,
        xdd_r: FloatArray,
        f_ext: FloatArray,
    ) -> FloatArray:
        m = self.model
        q = np.asarray(q_rad, dtype=np.float64)
        v = np.asarray(v_rad_per_s, dtype=np.float64)
        x_r, xd_r, xdd_r, f_ext = (
            np.asarray(a, dtype=np.float64) for a in (x_r, xd_r, xdd_r, f_ext)
        )
        x = m.position_ee_in_base(q)
        jac = m.jacobian_position(q)
        mass = m.mass_matrix(q)
        grav = m.gravity(q)
        dgrav = m.gravity_derivative(q)
        xdot = jac @ v

        # eq. (8), exact discretisation of ε = X_d − X_r
        u = -f_ext
        eps, eps_dot = self.dev[:, 0], self.dev[:, 1]
        x_d = x_r + eps
        xd_d = xd_r + eps_dot
        xdd_d = xdd_r + (u - self.c_s * eps_dot - self.k_s * eps) / self.m_s
        self.dev = np.array([self.phi[i] @ self.dev[i] + self.gamma[i] * u[i] for i in range(3)])

        e = x_d - x
        e_dot = xd_d - xdot
        lam_e = self.lam @ e
        lam_e_dot = self.lam @ e_dot
        aw = self.config.anti_windup
        if aw.enabled and aw.approach_speed_m_per_s is not None:
            lam_e, lam_e_dot = bounded_approach(lam_e, lam_e_dot, aw.approach_speed_m_per_s)
        r = e_dot + lam_e
        xd_star = xd_d + lam_e
        xdd_star = xdd_d + lam_e_dot

        est = self.est
        force = (
            est["a"] @ xdd_star
            + est["b"] @ xd_star
            + est["f"]
            + f_ext
            + (2.0 * self.k * np.eye(3) + est["k"]) @ r
        )  # eq. (3)

        dz = dead_zone(float(np.linalg.norm(force)), aw.k_f_n)  # eq. (10)
        if aw.enabled:
            c = scheduling(dz, aw.k_f_n, aw.delta)  # eq. (11)
            norm_r = float(np.linalg.norm(r))
            sliding = aw.k_f_n * r / norm_r if norm_r > 0.0 else np.zeros(3)
            force_hat = c * force + (1.0 - c) * sliding  # eq. (17)
        else:
            c = 1.0
            force_hat = force

        if self.posture.enabled:
            tp = posture_torque(q, v, grav, dgrav, self.posture)
            minv = np.linalg.inv(mass)
            a_task = np.linalg.inv(jac @ minv @ jac.T)  # eq. (2)
            jbar = minv @ jac.T @ a_task
            n_t = np.eye(4) - jac.T @ jbar.T  # eq. (9)
            torque = jac.T @ force_hat + n_t @ tp
        else:
            torque = jac.T @ force_hat
        if self.config.gains.task_gravity_feedforward:  # Jᵀ J̄ᵀ G
            minv = np.linalg.inv(mass)
            jbar = minv @ jac.T @ np.linalg.inv(jac @ minv @ jac.T)
            torque = torque + jac.T @ jbar.T @ grav
        current = np.clip(
            torque / self.torque_per_current, -self.current_limit, self.current_limit
        )  # eq. (18)

        speed = float(np.linalg.norm(xdot))
        dz_alpha = dz if aw.enabled else 0.0
        drive = {
            "f": r,
            "a": np.outer(r, xdd_star),
            "b": np.outer(r, xd_star),
            "k": np.outer(r, r),
        }
        for name, fg in self.forgetting.items():
            alpha = np.diag(
                np.array(fg.k_alpha0_per_s)
                + np.array(fg.k_alpha1_per_m) * speed
                + np.array(fg.k_alpha2_per_n_s) * dz_alpha
            )  # eq. (16)
            t = self.period_s
            est[name] = np.linalg.solve(
                np.eye(3) + t * alpha, est[name] + t * self.k_beta[name] @ (c * drive[name])
            )  # eqs. (12)-(15), forgetting implicit
        self.c = c
        self.dz_n = dz
        return current
