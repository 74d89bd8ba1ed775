"""T_ext and F_ext: the closed-form inverses equal numpy's, the dead zone, and the sign
convention end to end against the emulated arm (physics + sensors, no bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from calibration_helpers import TRUE_OFFSET, TRUE_SCALE
from hypothesis import example, given, settings
from hypothesis import strategies as st

from berthil.calibration import (
    AXIAL,
    CalibrationError,
    ExternalForceEstimator,
    ForceInverse,
    dead_zone,
    force_from_torque,
)
from berthil.calibration.derivation import random_poses
from berthil.calibration.external import force_from_torque_reference, force_if_well_conditioned
from berthil.config import load_config
from berthil.control.hold import HoldGains, JointHold
from berthil.drives import DriveSet
from berthil.emulator.simulation import ArmSimulation
from berthil.model import ArmModel

SIGMA_MIN = 0.01
EPS = float(np.finfo(np.float64).eps)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


@pytest.fixture(scope="module")
def model_phi(arm: ArmModel) -> np.ndarray:
    """φ of the model itself (noise-free fit)."""
    q = random_poses(arm, 100, 0)
    g = np.stack([arm.gravity(x) for x in q])
    phi_t, *_ = np.linalg.lstsq(AXIAL.evaluate_many(q), g, rcond=None)
    return np.asarray(phi_t.T)


def _jacobian(seed: int, singular_values: list[float]) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    v, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    return u @ np.diag(singular_values) @ v[:3]


@settings(max_examples=200, deadline=None)
@example(seed=149, log_s=[-2.5, -2.734375, -0.25], torque=[0.0, 0.0, 0.0, 1.0])  # found in CI
@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.floats(-4.0, -0.2), min_size=3, max_size=3),
    st.lists(st.floats(-5.0, 5.0), min_size=4, max_size=4),
)
def test_closed_form_inverses_equal_numpy(
    seed: int, log_s: list[float], torque: list[float]
) -> None:
    s = sorted((0.6 * 10.0**x for x in log_s), reverse=True)
    j = _jacobian(seed, s)
    for method in ForceInverse:
        if method is ForceInverse.PINV and s[-1] < 1e-3:
            continue  # normal equations: the plain inverse is compared where it is meaningful
        fast = force_from_torque(j.tolist(), torque, method, SIGMA_MIN, 0.02)
        ref = force_from_torque_reference(j, torque, method, SIGMA_MIN, 0.02)
        scale = max(float(np.max(np.abs(ref))), 1.0)
        tol = 1e-8
        if method is ForceInverse.PINV:
            # the normal equations' closed-form inverse of J Jᵀ divides by det(J Jᵀ) =
            # (s0 s1 s2)², computed from entries of size s0²: it keeps a relative accuracy
            # of about eps (s0/s1)² (s0/s2)² (seen: 6.5e-7 at s = 0.34, 1.9e-3, 1.1e-3)
            tol = max(tol, 100.0 * EPS * (s[0] / s[1]) ** 2 * (s[0] / s[2]) ** 2)
        assert np.allclose(fast.force_n, ref, rtol=0.0, atol=tol * scale), (method, s)
        if method is ForceInverse.SVD:
            assert fast.n_dropped == sum(x < SIGMA_MIN for x in s)
            # σ_min (reported, compared with the threshold): accurate while the second
            # singular value is comparable to the first (the arm loses one direction, at
            # the elbow-straight singularity); with two small ones to ~1e-3 of σ_max
            tol = 1e-4 * s[-1] if s[1] >= 0.1 * s[0] else 1e-3 * s[0]
            assert abs(fast.min_singular_value_m_per_rad - s[-1]) <= tol


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.floats(-3.0, -0.2), min_size=3, max_size=3),
    st.lists(st.floats(-5.0, 5.0), min_size=4, max_size=4),
    st.sampled_from([0.0, SIGMA_MIN, 0.05]),
)
def test_the_well_conditioned_shortcut_is_the_svd_inverse_where_nothing_is_dropped(
    seed: int, log_s: list[float], torque: list[float], sigma_min: float
) -> None:
    s = sorted((0.6 * 10.0**x for x in log_s), reverse=True)
    if sigma_min > 0.0 and abs(s[-1] - sigma_min) < 1e-6 * sigma_min:
        return  # on the threshold itself either decision is right
    j = _jacobian(seed, s).tolist()
    fast = force_if_well_conditioned(j, torque, sigma_min)
    full = force_from_torque(j, torque, ForceInverse.SVD, sigma_min)
    if s[-1] > sigma_min:
        assert fast is not None and full.n_dropped == 0
        scale = max(max(abs(x) for x in full.force_n), 1.0)
        assert np.allclose(fast, full.force_n, rtol=0.0, atol=1e-9 * scale)
    else:
        assert fast is None and full.n_dropped > 0


@pytest.mark.parametrize("method", list(ForceInverse))
def test_estimate_lists_equal_the_full_inverse_on_and_off_the_singularity(
    arm: ArmModel, model_phi: np.ndarray, method: ForceInverse
) -> None:
    est = _estimator(arm, model_phi, TRUE_SCALE, TRUE_OFFSET, (0.01, 0.01, 0.005, 0.005))
    est = est.with_method(method, damping_m_per_rad=0.02)
    rng = np.random.default_rng(9)
    dropped = 0
    for k, q in enumerate(random_poses(arm, 40, 8)):
        if k % 4 == 0:
            q[3] = math.radians(rng.uniform(-3.0, 3.0))  # elbow nearly straight: SVD drops
        t = arm.gravity(q) - arm.jacobian_position(q).T @ rng.normal(0.0, 3.0, 3)
        counts = np.rint(np.array(TRUE_OFFSET) + np.array(TRUE_SCALE) * t).tolist()
        jac = arm.jacobian_position(q).tolist()
        got = est.estimate_list(q.tolist(), counts, jac)
        full = force_from_torque(jac, got.torque_external_n_m, method, SIGMA_MIN, 0.02)
        assert np.allclose(got.f_ext_n, full.force_n, rtol=1e-12, atol=1e-12)
        assert got.n_dropped == full.n_dropped
        dropped += got.n_dropped
    assert (dropped > 0) == (method is ForceInverse.SVD)


def test_repeated_singular_values_and_zero_jacobian() -> None:
    j = _jacobian(1, [0.4, 0.4, 0.4])  # A = 0.16 I: a triple eigenvalue
    t = [1.0, -2.0, 0.5, 0.3]
    assert np.allclose(force_from_torque(j.tolist(), t).force_n, np.linalg.pinv(j.T) @ t)
    j2 = _jacobian(2, [0.5, 0.005, 0.005])  # two equal small ones: both dropped
    sol = force_from_torque(j2.tolist(), t, ForceInverse.SVD, SIGMA_MIN)
    assert sol.n_dropped == 2
    assert np.allclose(sol.force_n, force_from_torque_reference(j2, t, ForceInverse.SVD, SIGMA_MIN))
    zero = force_from_torque(np.zeros((3, 4)).tolist(), t, ForceInverse.SVD, SIGMA_MIN)
    assert zero.force_n == (0.0, 0.0, 0.0) and zero.n_dropped == 3
    # the shortcut leaves these to the full inverse: no direction to drop is not decided
    assert force_if_well_conditioned(np.zeros((3, 4)).tolist(), t, 0.0) is None
    assert force_if_well_conditioned(j2.tolist(), t, SIGMA_MIN) is None
    nan_j = j.copy()
    nan_j[1, 2] = math.nan
    assert force_if_well_conditioned(nan_j.tolist(), t, 0.0) is None


@settings(max_examples=100, deadline=None)
@given(st.floats(-10.0, 10.0), st.floats(0.0, 2.0), st.floats(0.0, 1e-3))
def test_dead_zone_is_the_continuous_shift_of_eq_10(x: float, w: float, h: float) -> None:
    y = dead_zone(x, w)
    assert dead_zone(-x, w) == -y  # odd
    assert abs(y) <= abs(x)
    assert (y == 0.0) == (abs(x) <= w)
    assert abs(dead_zone(x + h, w) - y) <= h + 1e-12  # 1-Lipschitz: continuous
    if abs(x) > w:
        assert abs(x - y) == pytest.approx(w)


def test_near_the_singularity_the_svd_inverse_drops_what_pinv_amplifies(arm: ArmModel) -> None:
    q = np.deg2rad([20.0, 10.0, 30.0, -0.5])  # elbow almost straight
    j = arm.jacobian_position(q)
    u, s, _ = np.linalg.svd(j)
    assert s[-1] < 0.2 * SIGMA_MIN
    f_true = np.array([0.0, 3.0, -4.0])
    f_true -= (u[:, -1] @ f_true) * u[:, -1]  # a force across the arm: the sensors see it
    noise = 0.003 * np.random.default_rng(5).standard_normal(4)  # a few mN·m
    t = j.T @ f_true + noise
    err = {}
    for method in ForceInverse:
        f = force_from_torque(j.tolist(), t, method, SIGMA_MIN, 0.05).force_n
        err[method] = float(np.linalg.norm(np.array(f) - f_true))
    assert err[ForceInverse.SVD] < 0.1
    assert err[ForceInverse.PINV] > 0.5  # noise / σ_min along the arm
    assert err[ForceInverse.PINV] > 10.0 * err[ForceInverse.SVD]
    assert err[ForceInverse.DAMPED] < err[ForceInverse.PINV]


def _estimator(arm: ArmModel, phi: np.ndarray, scale, offset, dz=(0.0, 0.0, 0.0, 0.0)):
    return ExternalForceEstimator(
        scale_counts_per_n_m=list(scale),
        offset_counts=list(offset),
        phi=phi,
        regressor=AXIAL,
        dead_zone_n_m=list(dz),
        min_singular_value_m_per_rad=SIGMA_MIN,
    )


def test_estimator_on_model_data_recovers_the_force_with_both_signs(
    arm: ArmModel, model_phi: np.ndarray
) -> None:
    est = _estimator(arm, model_phi, TRUE_SCALE, TRUE_OFFSET)
    for q in random_poses(arm, 20, 7):
        if abs(q[3]) < np.deg2rad(10.0):
            continue
        f_on_hand = np.array([2.0, -5.0, 3.0])
        j = arm.jacobian_position(q)
        tau = arm.gravity(q) - j.T @ f_on_hand  # what the gauges carry
        counts = TRUE_OFFSET + TRUE_SCALE * tau
        e = est.estimate(q, counts, j)
        assert np.allclose(e.torque_measured_n_m, tau)
        assert np.allclose(e.torque_gravity_n_m, arm.gravity(q), atol=1e-9)
        assert np.allclose(e.force_on_hand_in_base_n, f_on_hand, atol=1e-6)
        assert np.allclose(e.f_ext_n, -f_on_hand, atol=1e-6)  # the paper's sign
        assert e.unexplained_torque_n_m < 1e-9 and e.n_dropped == 0
    # a dead zone removes small torques, a torque no hand force explains is reported
    dz = _estimator(arm, model_phi, TRUE_SCALE, TRUE_OFFSET, dz=(0.5, 0.5, 0.5, 0.5))
    q = random_poses(arm, 1, 8)[0]
    counts = TRUE_OFFSET + TRUE_SCALE * (arm.gravity(q) + np.array([0.2, -0.4, 0.1, 0.0]))
    e = dz.estimate(q, counts, arm.jacobian_position(q))
    assert np.all(e.torque_external_n_m == 0.0) and np.all(e.f_ext_n == 0.0)
    elbow_only = est.with_method(ForceInverse.SVD)
    counts = TRUE_OFFSET + TRUE_SCALE * (arm.gravity(q) + np.array([1.0, -1.0, 1.0, 1.0]))
    assert elbow_only.estimate(q, counts, arm.jacobian_position(q)).unexplained_torque_n_m > 0.1


def test_estimator_refuses_inconsistent_parameters(model_phi: np.ndarray) -> None:
    kwargs = {
        "scale_counts_per_n_m": list(TRUE_SCALE),
        "offset_counts": list(TRUE_OFFSET),
        "phi": model_phi,
        "regressor": AXIAL,
        "dead_zone_n_m": [0.0] * 4,
    }
    ExternalForceEstimator(**kwargs)
    for key, bad, match in (
        ("phi", model_phi[:, :-1], r"shape \(4, 7\)"),
        ("scale_counts_per_n_m", [1.0, 0.0, 1.0, 1.0], "scales must be > 0"),
        ("dead_zone_n_m", [0.0, -0.1, 0.0, 0.0], "dead zone"),
        ("offset_counts", [0.0] * 3, "4 values"),
    ):
        with pytest.raises(CalibrationError, match=match):
            ExternalForceEstimator(**{**kwargs, key: bad})


def test_sign_convention_matches_the_emulator_truth(arm: ArmModel, model_phi: np.ndarray) -> None:
    """A push on the emulated hand, held by the hold law: the estimate from the raw bridge
    counts (true calibration, the model's φ) equals the world's force with the stated sign."""
    cfg = load_config()
    emu = ArmSimulation.from_config(cfg)
    drives = DriveSet.load()
    hold = JointHold(arm, drives, HoldGains.from_config(cfg.calibration.hold))
    target = np.deg2rad([30.0, 20.0, 40.0, -40.0])
    cal = emu.calibration
    est = _estimator(arm, model_phi, cal.scale_counts_per_n_m, cal.offset_counts)
    r = emu.reset(target)
    emu.world.push([3.0, -2.0, 4.0])
    estimates = []
    for k in range(400):
        q = drives.counts_to_rad(r.position_counts.astype(float))
        v = r.velocity_mrad_s / 1000.0
        r = emu.step_period(hold.command(q, v, target).current_ma)
        if k >= 300:
            q = drives.counts_to_rad(r.position_counts.astype(float))
            estimates.append(est.estimate(q, r.bridge_counts, arm.jacobian_position(q)))
    truth = emu.truth()
    f_hand = np.mean([e.force_on_hand_in_base_n for e in estimates], axis=0)
    f_ext = np.mean([e.f_ext_n for e in estimates], axis=0)
    assert np.allclose(truth.force_on_hand_in_base_n, [3.0, -2.0, 4.0])
    assert np.allclose(f_hand, truth.force_on_hand_in_base_n, atol=0.05)
    assert np.allclose(f_ext, truth.f_ext_paper_n, atol=0.05)
