"""The loop's state estimate (scalar Python on the cycle's shared model terms) equals the
straightforward numpy version of the same equations, cycle by cycle on seeded states."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from berthil.calibration import AXIAL, ExternalForceEstimator, ForceInverse
from berthil.calibration.derivation import random_poses
from berthil.calibration.external import force_from_torque_reference
from berthil.config import load_config
from berthil.control.law import ComplianceController
from berthil.drives import DriveSet
from berthil.loop.estimate import StateEstimator
from berthil.model import ArmModel, CycleTerms

FloatArray = npt.NDArray[np.float64]
PERIOD_S = 0.002
SCALE = [810.0, 790.0, 1210.0, 1190.0]
OFFSET = [31.0, -12.0, 7.5, 0.0]
DEAD_ZONE = [0.01, 0.01, 0.005, 0.005]
SIGMA_MIN = 0.01


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


@pytest.fixture(scope="module")
def phi(arm: ArmModel) -> FloatArray:
    q = random_poses(arm, 60, 3)
    g = np.stack([arm.gravity(x) for x in q])
    rng = np.random.default_rng(4)
    phi_t, *_ = np.linalg.lstsq(AXIAL.evaluate_many(q), g, rcond=None)
    return np.asarray(phi_t.T) * (1.0 + 0.05 * rng.standard_normal((4, AXIAL.n_terms)))


class ReferenceEstimator:
    """The estimate written plainly: numpy arrays, one ArmModel call per term, the numpy SVD
    inverse, φ @ W(q) (what the loop computed before it shared the cycle's model terms)."""

    def __init__(
        self, arm: ArmModel, phi: FloatArray, f_cut_hz: float, acc_cut_hz: float, compensate: bool
    ) -> None:
        self.arm, self.phi, self.compensate = arm, phi, compensate
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * f_cut_hz * PERIOD_S)
        self.beta = 1.0 - math.exp(-2.0 * math.pi * acc_cut_hz * PERIOD_S)
        self.armature = np.diag(np.array(arm.pinocchio_model.armature))
        self.qdd = np.zeros(4)
        self.v_prev: FloatArray | None = None
        self.f = np.zeros(3)

    def update(self, q: FloatArray, v: FloatArray, counts: FloatArray) -> dict[str, Any]:
        dyn = np.zeros(4)
        if self.compensate:
            if self.v_prev is not None:
                self.qdd = self.qdd + self.beta * ((v - self.v_prev) / PERIOD_S - self.qdd)
            self.v_prev = v
            dyn = (self.arm.mass_matrix(q) - self.armature) @ self.qdd + self.arm.coriolis(q, v)
        t_meas = (counts - np.array(OFFSET)) / np.array(SCALE)
        t_g = self.phi @ AXIAL.evaluate(q)
        x = t_meas - t_g - dyn
        t_ext = np.sign(x) * np.maximum(np.abs(x) - np.array(DEAD_ZONE), 0.0)
        jac = self.arm.jacobian_position(q)
        raw = force_from_torque_reference(jac, t_ext, ForceInverse.SVD, SIGMA_MIN)
        self.f = self.f + self.alpha * (raw - self.f)
        return {
            "qdd_rad_s2": self.qdd,
            "torque_dynamics_n_m": dyn,
            "torque_measured_n_m": t_meas,
            "torque_gravity_n_m": t_g,
            "torque_external_n_m": t_ext,
            "f_ext_raw_n": raw,
            "f_ext_n": self.f,
            "unexplained_torque_n_m": float(np.linalg.norm(t_ext - jac.T @ raw)),
        }


def _states(arm: ArmModel, phi: FloatArray, n: int) -> list[SimpleNamespace]:
    """Seeded cycles: poses away from the elbow-straight singularity, velocities, and bridge
    counts of gravity + a push at the hand + noise (some cycles inside the dead zone)."""
    rng = np.random.default_rng(11)
    lo, hi = arm.lower_limits_rad.copy(), arm.upper_limits_rad.copy()
    hi[3] = math.radians(-15.0)  # elbow bent: J keeps its rank
    out = []
    for k in range(n):
        q = rng.uniform(lo, hi)
        v = rng.normal(0.0, 0.4, 4)
        push = rng.normal(0.0, 3.0, 3) if k % 3 else np.zeros(3)
        tau = phi @ AXIAL.evaluate(q) - arm.jacobian_position(q).T @ push
        tau += rng.normal(0.0, 0.004, 4)
        counts = np.rint(np.array(OFFSET) + np.array(SCALE) * tau).astype(np.int64)
        out.append(
            SimpleNamespace(
                q_rad=q, v_rad_s=v, bridge_counts=counts, bridge_counts_list=counts.tolist()
            )
        )
    return out


@pytest.mark.parametrize(
    ("shared_terms", "compensate"), [(False, True), (True, True), (True, False)]
)
def test_state_estimate_equals_the_straightforward_numpy_version(
    arm: ArmModel, phi: FloatArray, shared_terms: bool, compensate: bool
) -> None:
    cfg = load_config()
    force = ExternalForceEstimator(
        scale_counts_per_n_m=SCALE,
        offset_counts=OFFSET,
        phi=phi,
        regressor=AXIAL,
        dead_zone_n_m=DEAD_ZONE,
        min_singular_value_m_per_rad=SIGMA_MIN,
    )
    est = StateEstimator(
        force, arm, 5.0, PERIOD_S, compensate_link_dynamics=compensate, acceleration_cutoff_hz=20.0
    )
    ref = ReferenceEstimator(arm, phi, 5.0, 20.0, compensate)
    ctl = ComplianceController(arm, DriveSet.load(), cfg.controller, PERIOD_S)
    inside = 0
    for fb in _states(arm, phi, 120):
        terms: CycleTerms | None = ctl.observe(fb.q_rad) if shared_terms else None
        est.update(fb, terms)  # type: ignore[arg-type]
        expected = ref.update(fb.q_rad, fb.v_rad_s, fb.bridge_counts.astype(np.float64))
        for name, value in expected.items():
            got = np.asarray(getattr(est, name), dtype=np.float64)
            assert np.allclose(got, value, rtol=1e-9, atol=1e-9), name
        inside += sum(x == 0.0 for x in est.torque_external_n_m)
    if not compensate:  # no push and no dynamics: some joints inside the dead zone
        assert 0 < inside < 120 * 4


def test_inverse_dynamics_is_m_qdd_plus_coriolis_plus_gravity(arm: ArmModel) -> None:
    terms = CycleTerms(arm)
    rng = np.random.default_rng(5)
    for q in random_poses(arm, 10, 6):
        v, a = rng.normal(0.0, 1.0, 4), rng.normal(0.0, 5.0, 4)
        terms.update(q)
        expected = arm.mass_matrix(q) @ a + arm.coriolis(q, v) + arm.gravity(q)
        assert np.allclose(terms.inverse_dynamics(v, a), expected, rtol=1e-10, atol=1e-10)
