"""The fast control step equals the plain numpy reference (eqs. (3)-(18)) on random states,
and each part of the law does what its equation says."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pytest
from control_reference import ReferenceController

from berthil.config import load_config
from berthil.config.schema import ControllerConfig
from berthil.control.antiwindup import bounded_approach, dead_zone, scheduling
from berthil.control.law import ComplianceController, NonFiniteControlError
from berthil.control.posture import (
    PostureParams,
    effort,
    effort_gradient,
    limit_spring_gradient,
)
from berthil.drives import DriveSet
from berthil.model import ArmModel, CycleTerms, SingularConfigurationError

FloatArray = npt.NDArray[np.float64]
SEED = 20261216
PERIOD_S = 0.002


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


@pytest.fixture(scope="module")
def drives() -> DriveSet:
    return DriveSet.load()


@pytest.fixture(scope="module")
def controller_config() -> ControllerConfig:
    return load_config().controller


def _variant(cfg: ControllerConfig, name: str) -> ControllerConfig:
    if name == "default":
        return cfg
    if name == "anti-windup off":
        return replace(cfg, anti_windup=replace(cfg.anti_windup, enabled=False))
    # (K_f raised with the posture torque off: else Jᵀ F̂ + G never reaches Sat, eq. (18))
    aw_60 = replace(cfg.anti_windup, k_f_n=60.0)
    if name == "posture off":
        return replace(cfg, posture=replace(cfg.posture, enabled=False), anti_windup=aw_60)
    if name == "posture off, no task gravity":
        gains = replace(cfg.gains, task_gravity_feedforward=False)
        posture = replace(cfg.posture, enabled=False)
        return replace(cfg, gains=gains, posture=posture, anti_windup=aw_60)
    if name == "f̂ carries the weight (paper), no approach bound":
        aw = replace(cfg.anti_windup, approach_speed_m_per_s=None)
        gains = replace(cfg.gains, task_gravity_feedforward=False)
        return replace(cfg, gains=gains, anti_windup=aw)
    if name == "no null-space gravity, zero start, speed forgetting":
        fg = replace(cfg.gains.forgetting_a, k_alpha1_per_m=(0.5, 1.0, 2.0))
        gains = replace(cfg.gains, initial_estimates="zero", forgetting_a=fg, forgetting_k=fg)
        return replace(cfg, gains=gains, posture=replace(cfg.posture, null_space_gravity=False))
    raise AssertionError(name)


def _random_cycles(arm: ArmModel, n: int, seed: int) -> list[tuple[FloatArray, ...]]:
    """States around the neutral pose, with errors and forces big enough to saturate."""
    rng = np.random.default_rng(seed)
    q0 = arm.neutral_pose_rad
    x0 = arm.position_ee_in_base(q0)
    lo, hi = arm.lower_limits_rad, arm.upper_limits_rad
    cycles = []
    for _ in range(n):
        q = np.clip(q0 + rng.normal(0.0, 0.15, 4), lo, hi)
        q[3] = min(q[3], math.radians(-10.0))  # away from the elbow singularity
        v = rng.normal(0.0, 0.5, 4)
        x_r = x0 + rng.normal(0.0, 0.03, 3)
        xd_r = rng.normal(0.0, 0.1, 3)
        xdd_r = rng.normal(0.0, 0.5, 3)
        f_ext = rng.normal(0.0, 8.0, 3)
        cycles.append((q, v, x_r, xd_r, xdd_r, f_ext))
    return cycles


@pytest.mark.parametrize(
    "variant",
    [
        "default",
        "anti-windup off",
        "posture off",
        "posture off, no task gravity",
        "f̂ carries the weight (paper), no approach bound",
        "no null-space gravity, zero start, speed forgetting",
    ],
)
def test_fast_step_equals_the_numpy_reference_on_random_states(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig, variant: str
) -> None:
    cfg = _variant(controller_config, variant)
    fast = ComplianceController(arm, drives, cfg, PERIOD_S)
    ref = ReferenceController(arm, drives, cfg, PERIOD_S)
    q_start = arm.neutral_pose_rad
    fast.reset(q_start)
    ref.reset(q_start)
    saturated = blended = bounded = 0
    cap = cfg.anti_windup.approach_speed_m_per_s if cfg.anti_windup.enabled else None
    lam = np.array(cfg.gains.lambda_per_s)
    for q, v, x_r, xd_r, xdd_r, f_ext in _random_cycles(arm, 150, SEED):
        if cap is not None:  # this cycle's ‖Λe‖ (X_d = ref's X_d, advanced in step)
            e = x_r + ref.dev[:, 0] - arm.position_ee_in_base(q)
            bounded += bool(np.linalg.norm(lam * e) > cap)
        current = fast.step(q, v, x_r.tolist(), xd_r.tolist(), xdd_r.tolist(), f_ext.tolist())
        expected = ref.step(q, v, x_r, xd_r, xdd_r, f_ext)
        np.testing.assert_allclose(current, expected, rtol=0, atol=1e-9)
        assert fast.c == pytest.approx(ref.c, abs=1e-12)
        assert fast.dz_n == pytest.approx(ref.dz_n, abs=1e-9)
        for name, key in (("f_hat", "f"), ("a_hat", "a"), ("b_hat", "b"), ("k_hat", "k")):
            np.testing.assert_allclose(
                getattr(fast, name), ref.est[key], rtol=1e-12, atol=1e-9, err_msg=name
            )
        saturated += fast.saturated
        blended += fast.c < 1.0
    # The comparison covered the saturated and (with the compensator) blended branches.
    assert saturated > 10
    if cfg.anti_windup.enabled:
        assert blended > 10
    if cap is not None:
        assert bounded > 10


@pytest.mark.parametrize("one_pass", [True, False])
def test_cycle_terms_match_the_model_api(arm: ArmModel, one_pass: bool) -> None:
    terms = CycleTerms(arm)
    assert terms._one_pass  # this pinocchio: the gravity-derivative pass leaves J and G
    terms._one_pass = one_pass  # False: the fallback for a pinocchio where it does not
    rng = np.random.default_rng(SEED)
    for _ in range(20):
        q = rng.uniform(arm.lower_limits_rad, arm.upper_limits_rad)
        terms.update(q)
        np.testing.assert_allclose(terms.x, arm.position_ee_in_base(q), rtol=0, atol=1e-14)
        np.testing.assert_allclose(terms.jac, arm.jacobian_position(q), rtol=0, atol=1e-14)
        np.testing.assert_allclose(terms.g, arm.gravity(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(terms.dg, arm.gravity_derivative(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(terms.mass, arm.mass_matrix(q), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(np.array(terms.mass), np.array(terms.mass).T)


# --------------------------------------------------------------------------- eq. (9)


def test_posture_torque_does_not_accelerate_the_hand(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    """eq. (9): Nᵀ T_p with Nᵀ = I − Jᵀ J̄ᵀ gives J M⁻¹ Nᵀ T_p = 0 (dynamically consistent)."""
    on = ComplianceController(arm, drives, controller_config, PERIOD_S)
    off_cfg = replace(controller_config, posture=replace(controller_config.posture, enabled=False))
    off = ComplianceController(arm, drives, off_cfg, PERIOD_S)
    for q, v, x_r, *_ in _random_cycles(arm, 20, SEED + 1):
        for ctl in (on, off):
            ctl.reset(q)
        # small errors: no saturation, c = 1, so the torques differ by Nᵀ T_p alone
        x_r = arm.position_ee_in_base(q)
        args = (q, 0.02 * v, x_r.tolist(), [0.0] * 3, [0.0] * 3, [0.0] * 3)
        on.step(*args)
        off.step(*args)
        assert not on.saturated and on.c == 1.0
        delta = np.array(on.torque_n_m) - np.array(off.torque_n_m)
        assert np.linalg.norm(delta) > 0.1  # the posture torque is there ...
        accel = arm.jacobian_position(q) @ np.linalg.solve(arm.mass_matrix(q), delta)
        np.testing.assert_allclose(accel, 0.0, atol=1e-9)  # ... and cannot move the hand


def test_effort_gradient_is_the_derivative_of_the_effort(arm: ArmModel) -> None:
    km = (14.4, 14.4, 9.0, 9.0)
    rng = np.random.default_rng(SEED)
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(arm.lower_limits_rad, arm.upper_limits_rad)
        grad = effort_gradient(arm.gravity(q), arm.gravity_derivative(q), km)
        for j in range(4):
            dq = np.zeros(4)
            dq[j] = h
            fd = (effort(arm.gravity(q + dq), km) - effort(arm.gravity(q - dq), km)) / (2 * h)
            assert grad[j] == pytest.approx(fd, abs=1e-6)


def test_limit_spring_acts_only_inside_the_band_and_pushes_inward(
    arm: ArmModel, controller_config: ControllerConfig
) -> None:
    params = PostureParams.from_config(
        controller_config.posture, arm.lower_limits_rad, arm.upper_limits_rad
    )
    band = params.limit_band_rad
    lo, hi = arm.lower_limits_rad, arm.upper_limits_rad
    middle = 0.5 * (lo + hi)
    np.testing.assert_array_equal(limit_spring_gradient(middle, params), 0.0)
    near_upper = hi - 0.25 * band
    near_lower = lo + 0.25 * band
    # gradient of B: positive near the upper limit (T_p = −k ∇B pushes down), negative near lower
    np.testing.assert_allclose(limit_spring_gradient(near_upper, params), 0.75 * band)
    np.testing.assert_allclose(limit_spring_gradient(near_lower, params), -0.75 * band)


# --------------------------------------------------------------------------- eqs. (10), (11), (17)


def test_dead_zone_and_scheduling_element() -> None:
    k_f, delta = 40.0, 0.5
    assert dead_zone(39.0, k_f) == 0.0
    assert dead_zone(40.0, k_f) == 0.0
    assert dead_zone(55.0, k_f) == pytest.approx(15.0)
    cs = [scheduling(dz, k_f, delta) for dz in np.linspace(0.0, 1e4, 200)]
    assert cs[0] == 1.0  # only the adaptive controller below the limit
    assert all(b < a for a, b in itertools.pairwise(cs))  # smooth, strictly decreasing
    assert 0.0 < cs[-1] < 1e-3  # → 0: only the sliding mode
    # the blended force of eq. (17) stays near K_f however large F grows
    for norm_f in (1e2, 1e3, 1e5):
        c = scheduling(dead_zone(norm_f, k_f), k_f, delta)
        assert c * norm_f + (1.0 - c) * k_f < 2.0 * k_f


def test_anti_windup_bounds_the_applied_force(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    """A huge error: with the compensator ‖F̂‖ stays near K_f; without, F̂ = F is huge.

    (The approach-speed bound is off here: it would shrink F itself, see below.)"""
    q = arm.neutral_pose_rad
    x = arm.position_ee_in_base(q)
    far = (x + np.array([0.3, 0.0, 0.0])).tolist()
    results = {}
    for enabled in (True, False):
        aw = replace(controller_config.anti_windup, enabled=enabled, approach_speed_m_per_s=None)
        cfg = replace(controller_config, anti_windup=aw)
        ctl = ComplianceController(arm, drives, cfg, PERIOD_S)
        ctl.reset(q)
        ctl.step(q, np.zeros(4), far, [0.0] * 3, [0.0] * 3, [0.0] * 3)
        results[enabled] = (ctl.c, np.linalg.norm(ctl.force_applied_n), np.linalg.norm(ctl.force_n))
    c_on, applied_on, force_on = results[True]
    c_off, applied_off, force_off = results[False]
    k_f = controller_config.anti_windup.k_f_n
    assert force_on == pytest.approx(force_off)  # eq. (3) is the same
    assert force_on > 10.0 * k_f
    assert c_on < 0.1
    assert applied_on < 1.5 * k_f
    assert c_off == 1.0
    assert applied_off == pytest.approx(force_off)


def test_bounded_approach_caps_the_speed_and_its_rate_is_the_derivative() -> None:
    v = 0.05
    rng = np.random.default_rng(SEED)
    for _ in range(20):
        le, led = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 5.0, 3)
        small = 0.5 * v * le / np.linalg.norm(le)
        out, out_dot = bounded_approach(small, led, v)  # within the bound: unchanged
        np.testing.assert_array_equal(out, small)
        np.testing.assert_array_equal(out_dot, led)
        out, out_dot = bounded_approach(le, led, v)  # beyond: length v, same direction
        assert np.linalg.norm(out) == pytest.approx(v)
        np.testing.assert_allclose(out / v, le / np.linalg.norm(le), atol=1e-12)
        h = 1e-7  # the rate is d/dt of the bounded vector along Λe(t) = le + t led
        ahead, _ = bounded_approach(le + h * led, led, v)
        behind, _ = bounded_approach(le - h * led, led, v)
        np.testing.assert_allclose(out_dot, (ahead - behind) / (2 * h), atol=1e-6)


def test_the_approach_bound_limits_the_push_on_a_far_off_hand(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    """Hand 3 cm from X_d at rest: r is Λe (2.4 m/s at Λ = 80/s) without the bound, the
    approach speed v with it; so F = 2k r shrinks by the same ratio and the compensator
    is not even needed (c = 1)."""
    q = arm.neutral_pose_rad
    far = (arm.position_ee_in_base(q) + np.array([0.0, 0.0, 0.03])).tolist()
    norm_r = {}
    for cap in (None, controller_config.anti_windup.approach_speed_m_per_s):
        aw = replace(controller_config.anti_windup, approach_speed_m_per_s=cap)
        cfg = replace(controller_config, anti_windup=aw)
        ctl = ComplianceController(arm, drives, cfg, PERIOD_S)
        ctl.reset(q)
        ctl.step(q, np.zeros(4), far, [0.0] * 3, [0.0] * 3, [0.0] * 3)
        e = np.array(ctl.error_m)
        lam = np.array(controller_config.gains.lambda_per_s)
        # first cycle at rest, G fed forward: f̂ = B̂ = K̂ = 0, ė = 0, Ẍ*_d = 0, so F = 2k r
        norm_r[cap] = (np.linalg.norm(ctl.force_n), ctl.c, np.linalg.norm(lam * e))
    (f_off, c_off, le_off), (f_on, c_on, le_on) = norm_r.values()
    assert le_off == pytest.approx(le_on) and le_off > 2.0  # the same 3 cm error, Λe > 2 m/s
    assert c_off < 0.2  # unbounded: ‖F‖ far beyond K_f
    assert c_on == 1.0
    assert f_on == pytest.approx(f_off * 0.05 / le_off, rel=0.05)


# --------------------------------------------------------------------------- eq. (18), guards


def test_currents_are_saturated_at_each_drive_limit(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    cfg = replace(
        controller_config, anti_windup=replace(controller_config.anti_windup, enabled=False)
    )
    ctl = ComplianceController(arm, drives, cfg, PERIOD_S)
    q = arm.neutral_pose_rad
    ctl.reset(q)
    far = (arm.position_ee_in_base(q) + np.array([0.0, -0.3, 0.3])).tolist()
    current = ctl.step(q, np.zeros(4), far, [0.0] * 3, [0.0] * 3, [0.0] * 3)
    assert ctl.saturated
    assert np.all(np.abs(current) <= drives.current_limit_ma)
    assert np.any(np.abs(current) == drives.current_limit_ma)
    np.testing.assert_allclose(
        ctl.torque_n_m, np.array(current) * drives.torque_per_current_n_m_per_ma
    )


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_input_never_becomes_a_current(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig, bad: float
) -> None:
    ctl = ComplianceController(arm, drives, controller_config, PERIOD_S)
    q = arm.neutral_pose_rad
    ctl.reset(q)
    x = arm.position_ee_in_base(q).tolist()
    before = list(ctl.current_ma)
    with pytest.raises(NonFiniteControlError, match="f_ext_paper_n") as info:
        ctl.step(q, np.zeros(4), x, [0.0] * 3, [0.0] * 3, [0.0, bad, 0.0])
    assert not all(math.isfinite(t) for t in info.value.torque_n_m)
    assert ctl.current_ma == before  # nothing of that cycle was kept as a command


def test_singular_pose_raises_a_typed_error(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    ctl = ComplianceController(arm, drives, controller_config, PERIOD_S)
    q = np.array([0.3, 0.2, -0.4, 0.0])  # elbow straight
    ctl.reset(arm.neutral_pose_rad)
    with pytest.raises(SingularConfigurationError):
        ctl.step(q, np.zeros(4), [0.0, 0.0, -0.6], [0.0] * 3, [0.0] * 3, [0.0] * 3)


def test_model_start_estimates_hold_the_arm_from_the_first_cycle(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    """initial_estimates = model: with no error the first torque is the model's gravity,
    Jᵀ J̄ᵀ G + Nᵀ G = G, the task part fed forward or as f̂ = J̄ᵀ G; plus the posture
    gradient, which lives in the null space."""
    q = arm.neutral_pose_rad
    jac = arm.jacobian_position(q)
    jbar = arm.dynamically_consistent_inverse(q)
    n_t = np.eye(4) - jac.T @ jbar.T
    from berthil.control.posture import posture_torque

    posture = PostureParams.from_config(
        controller_config.posture, arm.lower_limits_rad, arm.upper_limits_rad
    )
    assert posture.null_space_gravity
    tp = posture_torque(q, np.zeros(4), arm.gravity(q), arm.gravity_derivative(q), posture)
    expected = jac.T @ jbar.T @ arm.gravity(q) + n_t @ tp
    for feedforward in (True, False):
        gains = replace(controller_config.gains, task_gravity_feedforward=feedforward)
        ctl = ComplianceController(arm, drives, replace(controller_config, gains=gains), PERIOD_S)
        ctl.reset(q)
        assert (np.linalg.norm(ctl.f_hat) == 0.0) == feedforward
        x = arm.position_ee_in_base(q).tolist()
        ctl.step(q, np.zeros(4), x, [0.0] * 3, [0.0] * 3, [0.0] * 3)
        np.testing.assert_allclose(ctl.torque_n_m, expected, atol=1e-9, err_msg=str(feedforward))


def test_observe_shares_the_model_terms_with_the_next_step_only(
    arm: ArmModel, drives: DriveSet, controller_config: ControllerConfig
) -> None:
    a = ComplianceController(arm, drives, controller_config, PERIOD_S)
    b = ComplianceController(arm, drives, controller_config, PERIOD_S)
    q = arm.neutral_pose_rad
    for ctl in (a, b):
        ctl.reset(q)
    x = arm.position_ee_in_base(q).tolist()
    buf = q.copy()  # one array refilled in place every cycle, as a caller may do
    for k in range(5):
        buf[:] = q + 0.01 * k
        terms = a.observe(buf)
        np.testing.assert_allclose(terms.jac, arm.jacobian_position(buf), atol=1e-14)
        out_a = a.step(buf, np.zeros(4), x, [0.0] * 3, [0.0] * 3, [0.0] * 3)
        out_b = b.step(buf, np.zeros(4), x, [0.0] * 3, [0.0] * 3, [0.0] * 3)  # no observe
        assert out_a == out_b
    np.testing.assert_allclose(b.terms.x, arm.position_ee_in_base(buf), atol=1e-14)
