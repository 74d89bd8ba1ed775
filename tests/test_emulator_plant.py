"""The emulated plant: current → torque, limits, current-loop lag, friction, model error,
and the torque the strain gauges see (checked against pinocchio, an independent model)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pytest

from berthil.config import load_config
from berthil.emulator import ArmSimulation, ControlPeriodError, EmulatorError, PlantDivergedError
from berthil.emulator.plant import substeps_per_period
from berthil.errors import ConfigError
from berthil.model import ArmModel
from berthil.paths import ARM_MODEL_PATH

FloatArray = npt.NDArray[np.float64]
SEED = 20240612
G = 9.81
# drivers/drive_params.yaml, written out on purpose: torque constant [N·m/A] × gear ratio
JOINT_TORQUE_PER_A = np.array([0.030 * 160.0, 0.030 * 160.0, 0.030 * 100.0, 0.030 * 100.0])
LIMIT_MA = 3000.0
BODIES = ("shoulder_flexion_link", "shoulder_abduction_link", "upper_arm", "forearm", "hand")


def make(*overrides: str, period_s: float = 0.001) -> ArmSimulation:
    cfg = load_config(overrides=list(overrides))
    return ArmSimulation.from_config(cfg, period_s)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf(ARM_MODEL_PATH)


@pytest.fixture(scope="module")
def pin_model() -> tuple[pin.Model, pin.Data]:
    model = pin.buildModelFromMJCF(str(ARM_MODEL_PATH))
    return model, model.createData()


def random_poses(arm: ArmModel, n: int, seed: int = SEED, margin_rad: float = 0.05) -> FloatArray:
    rng = np.random.default_rng(seed)
    return rng.uniform(arm.lower_limits_rad + margin_rad, arm.upper_limits_rad - margin_rad, (n, 4))


def nominal_gravity_mujoco(q: FloatArray, zero_bodies: Sequence[str] = ()) -> FloatArray:
    """qfrc_bias at rest of the unmodified model file (optionally with bodies massless)."""
    m = mujoco.MjModel.from_xml_path(str(ARM_MODEL_PATH))
    for name in zero_bodies:
        m.body_mass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)] = 0.0
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    return np.array(d.qfrc_bias)


def plant_gravity(em: ArmSimulation, q: FloatArray) -> FloatArray:
    """qfrc_bias of the emulated plant at rest at q (reset evaluates the dynamics there)."""
    em.reset(q)
    return np.array(em.plant.mj_data.qfrc_bias)


# ---------------------------------------------------------------------- current → torque


def test_constant_current_applies_current_times_torque_constant_times_gear() -> None:
    em = make()
    rng = np.random.default_rng(SEED)
    for _ in range(5):
        current_ma = rng.uniform(-LIMIT_MA, LIMIT_MA, 4)
        for _ in range(3):  # free arm: it moves, the torque stays the same
            r = em.step_period(current_ma)
            expected = current_ma * 1e-3 * JOINT_TORQUE_PER_A
            np.testing.assert_allclose(em.plant.mj_data.qfrc_applied, expected, rtol=1e-12)
            np.testing.assert_allclose(em.truth().motor_torque_n_m, expected, rtol=1e-12)
            np.testing.assert_array_equal(r.current_ma, np.rint(current_ma))
            assert not r.current_limit_active.any()


def test_current_above_the_limit_gives_exactly_the_limit_torque_with_the_flag() -> None:
    em = make()
    cmd = np.array([3500.0, -4000.0, 3000.0, -2999.0])
    r = em.step_period(cmd)
    limit_torque = LIMIT_MA * 1e-3 * JOINT_TORQUE_PER_A
    expected = np.array([limit_torque[0], -limit_torque[1], limit_torque[2], -2999e-3 * 3.0])
    np.testing.assert_allclose(em.plant.mj_data.qfrc_applied, expected, rtol=1e-12)
    np.testing.assert_array_equal(r.current_limit_active, [True, True, False, False])
    np.testing.assert_array_equal(r.current_ma, [3000, -3000, 3000, -2999])
    # a command of 32767 mA (the INT16 maximum) on every joint, both signs
    for sign in (1.0, -1.0):
        r = em.step_period(np.full(4, sign * 32767.0))
        np.testing.assert_allclose(em.plant.mj_data.qfrc_applied, sign * limit_torque)
        assert r.current_limit_active.all()


def test_disabled_drive_applies_no_current() -> None:
    em = make()
    r = em.step_period(np.full(4, 1000.0), enabled=[True, False, True, False])
    np.testing.assert_array_equal(r.current_ma, [1000, 0, 1000, 0])
    assert em.plant.mj_data.qfrc_applied[1] == 0.0
    assert em.plant.mj_data.qfrc_applied[3] == 0.0


def test_current_limit_can_be_changed_at_run_time() -> None:
    em = make()
    em.set_current_limit_ma([1000.0, 3000.0, 3000.0, 3000.0])
    r = em.step_period(np.full(4, 1500.0))
    np.testing.assert_array_equal(r.current_ma, [1000, 1500, 1500, 1500])
    np.testing.assert_array_equal(r.current_limit_active, [True, False, False, False])
    with pytest.raises(EmulatorError):
        em.set_current_limit_ma([1.0, 2.0])


@pytest.mark.parametrize("tau_s", [0.010, 0.0047])
def test_current_loop_lag_reaches_63_percent_after_one_time_constant(tau_s: float) -> None:
    em = make(
        f"emulator.drive.current_loop_time_constant_s={tau_s}",
        "driver.applied_current_window_cycles=30",  # the master's check must cover the lag
    )
    step_ma = 2000.0
    times, currents = [], []
    for _ in range(int(3 * tau_s / 0.001) + 2):
        em.step_period(np.full(4, step_ma))
        times.append(em.time_s)
        currents.append(em.truth().applied_current_ma[0])
    i = np.array(currents) / step_ma
    t = np.array(times)
    first = t[np.argmax(i >= 1.0 - np.exp(-1.0))]  # first sample at or above 63.2 %
    assert tau_s <= first < tau_s + 0.001 + 1e-12  # within one physics step
    # the torque follows the current, not the command
    np.testing.assert_allclose(
        em.truth().motor_torque_n_m, em.truth().applied_current_ma * 1e-3 * JOINT_TORQUE_PER_A
    )
    np.testing.assert_allclose(i, 1.0 - np.exp(-t / tau_s), atol=1e-12)


def test_no_current_loop_lag_applies_the_command_at_once() -> None:
    em = make("emulator.drive.current_loop_time_constant_s=0")
    r = em.step_period(np.full(4, 1234.0))
    np.testing.assert_array_equal(r.current_ma, [1234] * 4)


# ---------------------------------------------------------------------- time step


def test_control_period_must_be_an_integer_multiple_of_the_time_step() -> None:
    assert substeps_per_period(0.002, 0.001) == 2
    assert substeps_per_period(1.0 / 500.0, 0.001) == 2
    assert substeps_per_period(0.001, 0.0005) == 2
    for bad in (0.0015, 1.0 / 300.0, 0.0005, 0.0, -0.001, float("nan")):
        with pytest.raises(ControlPeriodError) as ei:
            substeps_per_period(bad, 0.001)
        assert ei.value.timestep_s == 0.001
    with pytest.raises(ControlPeriodError, match="integer multiple"):
        make(period_s=0.0025)


def test_a_500_hz_period_runs_two_physics_steps() -> None:
    em = make(period_s=0.002)
    assert em.plant.substeps == 2
    em.step_period(np.zeros(4))
    em.step_period(np.zeros(4))
    assert em.time_s == pytest.approx(0.004, abs=1e-15)
    assert em.plant.mj_data.time == pytest.approx(0.004, abs=1e-12)


def test_bad_commands_are_refused() -> None:
    em = make()
    with pytest.raises(EmulatorError, match="4 finite"):
        em.step_period(np.zeros(3))
    with pytest.raises(EmulatorError, match="4 finite"):
        em.step_period([0.0, float("nan"), 0.0, 0.0])


def test_diverged_physics_is_reported_not_silently_reset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to ./MUJOCO_LOG.TXT
    em = make()
    em.reset(np.zeros(4), np.full(4, 1e12))  # beyond MuJoCo's velocity sanity bound
    with pytest.raises(PlantDivergedError):
        em.step_period(np.zeros(4))


# ---------------------------------------------------------------------- the torque sensor


def test_sensor_torque_in_motion_is_the_link_side_dynamics(
    arm: ArmModel, pin_model: tuple[pin.Model, pin.Data]
) -> None:
    """τ_sensor = M_link q̈ + C q̇ + G − Jᵀ F_on_hand: friction and armature not in it."""
    model, data = pin_model
    em = make("emulator.sensors.bridge.noise_sigma_counts=0")  # default friction is on
    em.reset(np.array([0.3, 0.2, 0.5, -0.6]), np.array([0.5, -0.3, 1.0, 0.8]))
    em.world.push([5.0, -3.0, 2.0])
    rng = np.random.default_rng(SEED)
    worst = 0.0
    differs = 0.0
    for _ in range(40):
        before = em.truth()
        em.step_period(rng.uniform(-1500.0, 1500.0, 4))
        after = em.truth()
        a = after.qacc_rad_per_s2
        # pinocchio's rnea includes the rotor armature; the sensor sits behind it
        tau_link = pin.rnea(model, data, before.q_rad, before.v_rad_per_s, a) - model.armature * a
        tau_link -= arm.jacobian_position(before.q_rad).T @ after.force_on_hand_in_base_n
        worst = max(worst, float(np.max(np.abs(after.sensor_torque_n_m - tau_link))))
        differs = max(
            differs, float(np.max(np.abs(after.sensor_torque_n_m - after.motor_torque_n_m)))
        )
    assert worst < 1e-9
    assert differs > 0.1  # friction and rotor inertia really separate motor and sensor torque


def test_friction_damping_and_armature_come_from_config() -> None:
    em = make(
        "emulator.drive.coulomb_friction_n_m=[0.1, 0.2, 0.3, 0.4]",
        "emulator.model_error.friction_scale=[1.0, 2.0, 1.0, 0.5]",
        "emulator.model_error.damping_scale=[2.0, 1.0, 0.0, 1.0]",
        "emulator.model_error.armature_scale=[1.0, 1.5, 1.0, 1.0]",
    )
    m = em.plant.mj_model
    np.testing.assert_allclose(m.dof_frictionloss, [0.1, 0.4, 0.3, 0.2])
    np.testing.assert_allclose(m.dof_damping, [2.0, 1.0, 0.0, 0.5])  # file: 1, 1, 0.5, 0.5
    np.testing.assert_allclose(m.dof_armature, [0.02816, 1.5 * 0.02816, 0.011, 0.011])


def test_coulomb_friction_holds_the_arm_against_a_small_torque() -> None:
    q0 = np.array([0.0, 0.0, 0.3, 0.0])  # humeral rotation does not feel gravity here
    cmd = np.array([0.0, 0.0, 0.8 * 0.15 / 3.0e-3, 0.0])  # 80 % of its 0.15 N·m friction
    stuck = make()
    stuck.reset(q0)
    free = make("emulator.model_error.friction_scale=[1.0, 1.0, 0.0, 1.0]")
    free.reset(q0)
    for _ in range(200):
        stuck.step_period(cmd)
        free.step_period(cmd)
    assert abs(stuck.truth().q_rad[2] - 0.3) < 5e-4  # only the soft constraint's creep
    assert free.truth().q_rad[2] - 0.3 > 0.03  # 0.12 N·m against 0.5 N·m·s/rad damping


# ---------------------------------------------------------------------- model error


@pytest.mark.parametrize("q", [np.array([0.3, 0.2, 0.5, -0.6]), np.array([-0.5, 0.7, -1.2, 0.4])])
def test_mass_scale_scales_the_gravity_torque(q: FloatArray, arm: ArmModel) -> None:
    everything = ", ".join(f"{b}: 1.2" for b in BODIES)
    em = make(f"emulator.model_error.link_mass_scale={{{everything}}}")
    np.testing.assert_allclose(plant_gravity(em, q), 1.2 * arm.gravity(q), rtol=1e-10, atol=1e-12)
    # only the distal links heavier: the torque changes by 0.2 × their own gravity torque
    em = make("emulator.model_error.link_mass_scale={forearm: 1.2, hand: 1.2}")
    distal = nominal_gravity_mujoco(q, zero_bodies=BODIES[:3])
    expected = arm.gravity(q) + 0.2 * distal
    np.testing.assert_allclose(plant_gravity(em, q), expected, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(distal)) > 0.5  # the check is not vacuous


def test_payload_model_error_adds_jacobian_transpose_m_g(arm: ArmModel) -> None:
    mass_kg = 0.75
    em = make(f"emulator.model_error.payload_mass_kg={mass_kg}")
    for q in random_poses(arm, 5):
        g_plant = plant_gravity(em, q)
        jac = em.plant.jacobian_position_ee()  # mj_jacSite at the end_effector site
        # the weight pulls the hand down: the joints must hold Jᵀ (0, 0, m g) more
        expected = nominal_gravity_mujoco(q) + jac.T @ np.array([0.0, 0.0, mass_kg * G])
        np.testing.assert_allclose(g_plant, expected, atol=1e-10)
        np.testing.assert_allclose(
            g_plant,
            arm.gravity(q) + arm.jacobian_position(q).T @ np.array([0.0, 0.0, mass_kg * G]),
            atol=1e-10,
        )
    assert em.truth().payload_mass_kg == 0.0  # a plant property, not a world event


def test_inertia_scale_changes_the_inertia_not_the_gravity(arm: ArmModel) -> None:
    em = make("emulator.model_error.link_inertia_scale={upper_arm: 3.0}")
    q = np.array([0.1, 0.3, 0.2, -0.7])
    np.testing.assert_allclose(plant_gravity(em, q), arm.gravity(q), atol=1e-12)
    mass = np.zeros((4, 4))
    mujoco.mj_fullM(em.plant.mj_model, em.plant.mj_data, mass)
    nominal = arm.mass_matrix(q)
    # humeral rotation about the upper arm's own axis: 0.0016 kg·m² becomes 0.0048
    assert mass[2, 2] - nominal[2, 2] == pytest.approx(2.0 * 0.0016, rel=1e-6)


def test_unknown_body_in_model_error_is_refused() -> None:
    with pytest.raises(ConfigError) as ei:
        make("emulator.model_error.link_mass_scale={elbow: 1.1}")
    assert ei.value.key_path == "emulator.model_error.link_mass_scale.elbow"
    assert "forearm" in ei.value.reason  # lists the bodies there are


# ---------------------------------------------------------------------- config


@pytest.mark.parametrize(
    ("override", "key_path", "fragment"),
    [
        ("emulator.timestep_s=0.002", "emulator.timestep_s", "<= 0.001"),
        (
            "emulator.drive.current_loop_time_constant_s=-1",
            "emulator.drive.current_loop_time_constant_s",
            ">= 0.0",
        ),
        (
            "emulator.model_error.damping_scale=[1, 1, 1]",
            "emulator.model_error.damping_scale",
            "exactly 4",
        ),
        (
            "emulator.model_error.link_mass_scale.hand=0",
            "emulator.model_error.link_mass_scale.hand",
            "> 0.0",
        ),
        (
            "emulator.model_error.payload_mass_kg=-0.1",
            "emulator.model_error.payload_mass_kg",
            ">= 0.0",
        ),
        (
            "emulator.drive.coulomb_friction=[0, 0, 0, 0]",
            "emulator.drive.coulomb_friction",
            "unknown key",
        ),
    ],
)
def test_bad_plant_config_is_refused_naming_the_key(
    override: str, key_path: str, fragment: str
) -> None:
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=[override])
    assert ei.value.key_path == key_path
    assert fragment in str(ei.value)


def test_initial_pose_outside_the_joint_limits_is_refused() -> None:
    with pytest.raises(ConfigError) as ei:
        make("emulator.initial_position_deg=[0, 0, 0, 60]")
    assert ei.value.key_path == "emulator.initial_position_deg[3]"


def test_emulator_package_import_is_light() -> None:
    code = (
        "import sys, berthil.emulator; "
        "print(','.join(m for m in ('mujoco', 'numpy', 'pinocchio') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == ""
