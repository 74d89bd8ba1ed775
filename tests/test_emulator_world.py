"""The outside world: force profiles, hung payloads, the clamp and obstacles, alone
(pure) and acting on the emulated arm, with the sign convention of the bridges."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from berthil.config import load_config
from berthil.emulator import ArmSimulation, EmulatorError, World
from berthil.errors import ConfigError
from berthil.model import ArmModel
from berthil.paths import ARM_MODEL_PATH

FloatArray = npt.NDArray[np.float64]
SEED = 20240614
G = 9.81
DT = 0.001
ZERO3 = (0.0, 0.0, 0.0)
SIGMA = 2.0


def make(*overrides: str) -> ArmSimulation:
    base = [
        "emulator.drive.coulomb_friction_n_m=[0, 0, 0, 0]",  # friction would hide errors
        f"emulator.sensors.bridge.noise_sigma_counts={SIGMA}",
    ]
    return ArmSimulation.from_config(load_config(overrides=base + list(overrides)), DT)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf(ARM_MODEL_PATH)


def poses(arm: ArmModel, n: int, seed: int = SEED) -> FloatArray:
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.lower_limits_rad + 0.05, arm.upper_limits_rad - 0.05, (n, 4))
    q[:, 3] = np.where(q[:, 3] >= 0, 1, -1) * np.maximum(np.abs(q[:, 3]), 0.2)  # bent elbow
    return q


def hold(em: ArmSimulation, q: FloatArray, torque_n_m: FloatArray, periods: int = 20) -> FloatArray:
    """Reset at q, command the current for ``torque_n_m`` and return the mean bridge
    torque (TRUE calibration) over the last half of the periods [N·m]."""
    em.reset(q)
    k = em.drives.torque_per_current_n_m_per_ma
    out = []
    for _ in range(periods):
        r = em.step_period(torque_n_m / k)
        out.append(em.calibration.counts_to_torque_n_m(r.bridge_counts))
    mean: FloatArray = np.mean(out[periods // 2 :], axis=0)
    return mean


def noise_tol(em: ArmSimulation, periods: int = 10) -> FloatArray:
    """Bound on the error of a difference of two means of ``periods`` readings [N·m]."""
    per_reading = math.sqrt(SIGMA**2 + 1.0 / 12.0)
    tol: FloatArray = (
        2.0 * 4.0 * per_reading / math.sqrt(periods) / em.calibration.scale_counts_per_n_m
    )
    return tol


# ---------------------------------------------------------------------- profiles (pure)


def test_step_ramp_and_pulse_follow_their_profile() -> None:
    w = World()
    f = np.array([3.0, -4.0, 12.0])
    step = w.push(f, profile="step", start_s=1.0, duration_s=0.5)
    ramp = w.push(f, profile="ramp", start_s=2.0, duration_s=1.0)
    pulse = w.push(f, profile="pulse", start_s=4.0, duration_s=0.2)
    cases = [
        (0.999, step, 0.0),
        (1.0, step, 1.0),
        (1.49, step, 1.0),
        (1.5, step, 0.0),
        (2.0, ramp, 0.0),
        (2.25, ramp, 0.25),
        (2.9, ramp, 0.9),
        (3.0, ramp, 0.0),
        (4.05, pulse, math.sin(math.pi * 0.25)),
        (4.1, pulse, 1.0),
        (4.2, pulse, 0.0),
    ]
    for t, ev, shape in cases:
        np.testing.assert_allclose(ev.force_n(t), shape * f, atol=1e-12, err_msg=f"t={t}")
        np.testing.assert_allclose(w.force_on_hand_n(t, ZERO3, ZERO3), shape * f, atol=1e-12)
    assert w.idle  # every event is over and dropped


def test_events_add_up_and_a_step_without_duration_lasts() -> None:
    w = World()
    w.push([1.0, 0.0, 0.0], start_s=0.0)
    w.push([0.0, 2.0, 0.0], profile="ramp", start_s=0.0, duration_s=2.0)
    np.testing.assert_allclose(w.force_on_hand_n(1.0, ZERO3, ZERO3), [1.0, 1.0, 0.0])
    np.testing.assert_allclose(w.force_on_hand_n(1e6, ZERO3, ZERO3), [1.0, 0.0, 0.0])
    assert w.active_labels(1e6) == ("force_step#1",)


def test_run_time_events_start_now_and_release_ends_them() -> None:
    w = World()
    w.now_s = 3.0
    ev = w.push([0.0, 0.0, -5.0])
    assert ev.start_s == 3.0
    w.now_s = 4.0
    w.release(ev)
    np.testing.assert_allclose(w.force_on_hand_n(3.5, ZERO3, ZERO3), [0.0, 0.0, -5.0])
    np.testing.assert_allclose(w.force_on_hand_n(4.0, ZERO3, ZERO3), ZERO3)


def test_bad_run_time_events_are_refused() -> None:
    w = World()
    with pytest.raises(EmulatorError, match="duration"):
        w.push([1.0, 0.0, 0.0], profile="ramp")
    with pytest.raises(EmulatorError, match="profile"):
        w.push([1.0, 0.0, 0.0], profile="sine", duration_s=1.0)  # type: ignore[arg-type]
    with pytest.raises(EmulatorError, match="3 finite"):
        w.push([1.0, 0.0])
    with pytest.raises(EmulatorError, match="mass_kg"):
        w.hang_payload(-1.0)
    with pytest.raises(EmulatorError, match="zero vector"):
        w.add_obstacle(ZERO3, ZERO3, 1000.0, 0.0)
    with pytest.raises(EmulatorError, match="stiffness"):
        w.clamp(1e9, 0.0)


def test_payload_schedule() -> None:
    w = World()
    w.hang_payload(0.5, start_s=1.0, duration_s=1.0)
    w.hang_payload(0.25, start_s=1.5)
    assert [w.payload_mass_kg(t) for t in (0.5, 1.0, 1.6, 2.0, 99.0)] == [
        0.0,
        0.5,
        0.75,
        0.25,
        0.25,
    ]


def test_clamp_is_a_spring_damper_to_where_the_hand_was() -> None:
    w = World()
    c = w.clamp(2000.0, 50.0, start_s=0.0, duration_s=1.0)
    p0 = (0.1, 0.2, -0.3)
    np.testing.assert_allclose(w.force_on_hand_n(0.0, p0, ZERO3), ZERO3)
    assert c.anchor_in_base == p0
    f = w.force_on_hand_n(0.5, (0.11, 0.2, -0.32), (0.0, 1.0, 0.0))
    np.testing.assert_allclose(f, [-20.0, -50.0, 40.0])
    np.testing.assert_allclose(w.force_on_hand_n(1.0, (0.11, 0.2, -0.32), ZERO3), ZERO3)


def test_obstacle_pushes_back_only_while_the_hand_is_inside() -> None:
    w = World()
    k, c = 5000.0, 20.0
    w.add_obstacle((0.0, 0.0, -0.5), (0.0, 0.0, 2.0), k, c)  # floor at z = -0.5, normal +z
    np.testing.assert_allclose(w.force_on_hand_n(0.0, (0.3, 0.1, -0.49), ZERO3), ZERO3)
    np.testing.assert_allclose(w.force_on_hand_n(0.0, (0.3, 0.1, -0.503), ZERO3), [0, 0, k * 0.003])
    # moving in adds damping, moving out fast never pulls
    np.testing.assert_allclose(
        w.force_on_hand_n(0.0, (0.3, 0.1, -0.503), (0.0, 0.0, -0.1)), [0, 0, k * 0.003 + c * 0.1]
    )
    np.testing.assert_allclose(w.force_on_hand_n(0.0, (0.3, 0.1, -0.503), (0, 0, 10.0)), ZERO3)


# ---------------------------------------------------------------------- on the arm


def test_a_push_changes_the_bridges_by_minus_jacobian_transpose_f(arm: ArmModel) -> None:
    """τ_sensor = G − Jᵀ F_on_hand: a push F changes the readings by −Jᵀ F = Jᵀ F_ext."""
    em = make()
    rng = np.random.default_rng(SEED)
    for q in poses(arm, 6):
        force = rng.uniform(-15.0, 15.0, 3)
        em.reset(q)
        jac = em.plant.jacobian_position_ee()  # MuJoCo mj_jacSite at end_effector
        np.testing.assert_allclose(jac, arm.jacobian_position(q), atol=1e-12)
        g = arm.gravity(q)
        free = hold(em, q, g)
        em.reset(q)  # time 0, world back to its (empty) script
        em.world.push(force, start_s=0.0)
        k = em.drives.torque_per_current_n_m_per_ma
        readings = []
        for _ in range(20):
            r = em.step_period((g - jac.T @ force) / k)
            readings.append(em.calibration.counts_to_torque_n_m(r.bridge_counts))
        pushed = np.mean(readings[10:], axis=0)
        truth = em.truth()
        np.testing.assert_allclose(truth.q_rad, q, atol=1e-9)  # the push really is −JᵀF
        np.testing.assert_allclose(truth.force_on_hand_in_base_n, force)
        np.testing.assert_allclose(truth.f_ext_paper_n, -force)
        assert np.all(np.abs(pushed - free - (-jac.T @ force)) <= noise_tol(em))
        assert truth.active_events == ("force_step#1",)


def test_a_hung_payload_changes_the_bridges_by_jacobian_transpose_m_g(arm: ArmModel) -> None:
    em = make()
    mass_kg = 1.5
    weight_n = np.array([0.0, 0.0, -mass_kg * G])  # force of the payload ON the hand
    for q in poses(arm, 5, SEED + 1):
        jac = arm.jacobian_position(q)
        g = arm.gravity(q)
        free = hold(em, q, g)
        em.reset(q)
        em.world.hang_payload(mass_kg, start_s=0.0)
        k = em.drives.torque_per_current_n_m_per_ma
        readings = []
        expected_change = -jac.T @ weight_n  # = Jᵀ (0, 0, m g): the joints hold more
        for _ in range(20):
            r = em.step_period((g + expected_change) / k)
            readings.append(em.calibration.counts_to_torque_n_m(r.bridge_counts))
        truth = em.truth()
        np.testing.assert_allclose(truth.q_rad, q, atol=1e-9)  # the payload weighs m g
        np.testing.assert_allclose(truth.force_on_hand_in_base_n, weight_n)
        assert truth.payload_mass_kg == mass_kg
        change = np.mean(readings[10:], axis=0) - free
        assert np.all(np.abs(change - expected_change) <= noise_tol(em))


def test_a_hung_payload_has_inertia_too() -> None:
    em = make()
    q = np.array([0.0, 0.0, 0.0, -0.8])
    em.reset(q)
    em.world.hang_payload(2.0, start_s=0.0)
    em.step_period(np.zeros(4))
    mass = np.zeros((4, 4))
    mujoco.mj_fullM(em.plant.mj_model, em.plant.mj_data, mass)
    jac = em.plant.jacobian_position_ee()
    heavy = mass.copy()
    em.reset(q)
    em.step_period(np.zeros(4))
    mujoco.mj_fullM(em.plant.mj_model, em.plant.mj_data, mass)
    np.testing.assert_allclose(heavy - mass, 2.0 * jac.T @ jac, atol=1e-4)  # point mass


def test_scripted_ramp_and_pulse_act_on_the_arm_with_their_profile() -> None:
    em = make(
        "emulator.world.forces=[{profile: ramp, start_s: 0.01, duration_s: 0.02,"
        " peak_force_n: [0, 0, 10]}, {profile: pulse, start_s: 0.04, duration_s: 0.01,"
        " peak_force_n: [4, 0, 0]}]"
    )
    seen = {}
    for _ in range(60):
        em.step_period(np.zeros(4))
        t = em.truth()
        seen[round((t.time_s - DT) / DT)] = t.force_on_hand_in_base_n  # force over [t−dt, t)
    np.testing.assert_allclose(seen[5], ZERO3)
    np.testing.assert_allclose(seen[10], ZERO3)
    np.testing.assert_allclose(seen[15], [0, 0, 2.5], atol=1e-9)
    np.testing.assert_allclose(seen[29], [0, 0, 9.5], atol=1e-9)
    np.testing.assert_allclose(seen[30], ZERO3)
    np.testing.assert_allclose(seen[42], [4 * math.sin(math.pi * 0.2), 0, 0], atol=1e-9)
    np.testing.assert_allclose(seen[45], [4, 0, 0], atol=1e-9)
    np.testing.assert_allclose(seen[50], ZERO3)
    # reset brings the scripted events back
    em.reset()
    assert len(em.world.events) == 2


def test_the_clamp_holds_the_hand_against_a_large_current_and_release_frees_it() -> None:
    em = make()
    q = np.array([0.3, 0.4, 0.2, -0.8])
    em.reset(q)
    clamp = em.world.clamp(1.0e5, 500.0)
    start = em.truth().position_ee_in_base
    push = np.array([2500.0, 2500.0, 0.0, -2500.0])  # plus gravity, uncompensated
    worst = 0.0
    for _ in range(300):
        em.step_period(push)
        worst = max(worst, float(np.linalg.norm(em.truth().position_ee_in_base - start)))
    truth = em.truth()
    assert worst < 3e-3  # [m], transient of the sudden 2.5 A
    assert np.linalg.norm(truth.position_ee_in_base - start) < 1e-3  # held
    assert np.linalg.norm(truth.force_on_hand_in_base_n) > 10.0  # it really works hard
    assert truth.active_events == (clamp.label,)
    em.world.release(clamp)
    for _ in range(200):
        em.step_period(push)
    assert np.linalg.norm(em.truth().position_ee_in_base - start) > 0.05
    np.testing.assert_allclose(em.truth().force_on_hand_in_base_n, ZERO3)


def test_run_time_events_start_at_the_emulators_simulated_time() -> None:
    em = make()
    for _ in range(25):
        em.step_period(np.zeros(4))
    assert em.world.now_s == pytest.approx(0.025, abs=1e-15)
    push = em.world.push([0.0, 5.0, 0.0], duration_s=0.01)
    assert push.start_s == pytest.approx(0.025)
    em.step_period(np.zeros(4))
    np.testing.assert_allclose(em.truth().force_on_hand_in_base_n, [0.0, 5.0, 0.0])
    for _ in range(10):
        em.step_period(np.zeros(4))
    np.testing.assert_allclose(em.truth().force_on_hand_in_base_n, ZERO3)


def test_scripted_clamp_from_config_and_refusal_of_bad_events() -> None:
    em = make(
        "emulator.world.clamps=[{start_s: 0.005, duration_s: 0.05, stiffness_n_per_m: 5000,"
        " damping_n_s_per_m: 50}]"
    )
    labels = []
    for _ in range(60):
        em.step_period(np.zeros(4))
        labels.append(em.truth().active_events)
    assert labels[4] == () and labels[5] == ("clamp#1",) and labels[55] == ()
    with pytest.raises(ConfigError) as ei:
        load_config(
            overrides=[
                "emulator.world.forces=[{profile: ramp, start_s: 0, duration_s: null,"
                " peak_force_n: [1, 0, 0]}]"
            ]
        )
    assert ei.value.key_path == "emulator.world.forces[0].duration_s"
    with pytest.raises(ConfigError) as ei:
        load_config(
            overrides=[
                "emulator.world.obstacles=[{start_s: 0, duration_s: null, point_in_base_m:"
                " [0, 0, 0], normal_in_base: [0, 0, 0], stiffness_n_per_m: 100,"
                " damping_n_s_per_m: 0}]"
            ]
        )
    assert ei.value.key_path == "emulator.world.obstacles[0].normal_in_base"
    with pytest.raises(ConfigError) as ei:
        load_config(
            overrides=[
                "emulator.world.clamps=[{start_s: 0, duration_s: 1,"
                " stiffness_n_per_m: 1e7, damping_n_s_per_m: 0}]"
            ]
        )
    assert ei.value.key_path == "emulator.world.clamps[0].stiffness_n_per_m"


def test_obstacle_force_on_the_arm_is_zero_outside_and_k_depth_inside(arm: ArmModel) -> None:
    em = make()
    q = np.array([0.2, 0.3, 0.1, -0.6])
    k = 8000.0
    hand = arm.position_ee_in_base(q)
    normal = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
    for depth_m in (-0.01, 0.0, 0.002, 0.005):
        em.reset(q)
        em.world.add_obstacle(hand + depth_m * normal, normal, k, 30.0, start_s=0.0)
        em.step_period(arm.gravity(q) / em.drives.torque_per_current_n_m_per_ma)
        f = em.truth().force_on_hand_in_base_n  # over the first step: hand at rest at q
        np.testing.assert_allclose(f, k * max(depth_m, 0.0) * normal, atol=1e-9)
