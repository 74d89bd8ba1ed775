"""Tests of the arm model: MuJoCo and pinocchio agree on models/bert2_arm.xml, the
derivatives match finite differences, eq. (2) holds, and bad files are refused."""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from berthil.errors import ModelError
from berthil.model import ArmModel, ArmQuantities, SingularConfigurationError
from berthil.paths import ARM_MODEL_PATH, REPO_ROOT

FloatArray = npt.NDArray[np.float64]

SEED = 20240611
N_CONFIGS = 100
AGREE_TOL = 1e-9  # MuJoCo vs pinocchio, absolute
G = 9.81

UPPER_ARM_M = 0.27325
FOREARM_M = 0.2308
WRIST_TO_PALM_CENTRE_M = 0.095 + 0.045
ARM_LENGTH_M = UPPER_ARM_M + FOREARM_M + WRIST_TO_PALM_CENTRE_M


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf(ARM_MODEL_PATH)


@pytest.fixture(scope="module")
def mj() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(ARM_MODEL_PATH))
    return model, mujoco.MjData(model)


def random_configs(arm: ArmModel, n: int = N_CONFIGS, seed: int = SEED) -> FloatArray:
    rng = np.random.default_rng(seed)
    return rng.uniform(arm.lower_limits_rad, arm.upper_limits_rad, size=(n, arm.nq))


def random_velocities(n: int = N_CONFIGS, seed: int = SEED + 1) -> FloatArray:
    return np.random.default_rng(seed).uniform(-2.0, 2.0, size=(n, 4))


def well_conditioned_configs(arm: ArmModel, n: int = 50, seed: int = SEED + 2) -> FloatArray:
    """Random configurations with |elbow| >= 10° (elbow 0 is the Jacobian singularity)."""
    q = random_configs(arm, n, seed)
    sign = np.where(q[:, 3] >= 0.0, 1.0, -1.0)
    q[:, 3] = sign * np.maximum(np.abs(q[:, 3]), np.deg2rad(10.0))
    return q


# --------------------------------------------------------------------------- MuJoCo vs pinocchio


def mujoco_terms(
    mj: tuple[mujoco.MjModel, mujoco.MjData], q: FloatArray, v: FloatArray
) -> dict[str, FloatArray]:
    model, data = mj
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
    data.qpos[:] = q
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    gravity = data.qfrc_bias.copy()
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, site)
    position = data.site_xpos[site].copy()
    data.qvel[:] = v
    mujoco.mj_forward(model, data)
    coriolis = data.qfrc_bias - gravity
    return {
        "gravity": gravity,
        "mass_matrix": mass,
        "jacobian_position": jacp,
        "position_ee_in_base": position,
        "coriolis": coriolis,
    }


def test_mujoco_loads_the_same_structure(
    arm: ArmModel, mj: tuple[mujoco.MjModel, mujoco.MjData]
) -> None:
    model, _ = mj
    names = tuple(model.joint(i).name for i in range(model.njnt))
    assert names == arm.joint_names
    assert model.nq == model.nv == arm.nq == 4
    np.testing.assert_array_equal(model.jnt_range[:, 0], arm.lower_limits_rad)
    np.testing.assert_array_equal(model.jnt_range[:, 1], arm.upper_limits_rad)
    np.testing.assert_allclose(
        np.rad2deg(arm.upper_limits_rad), [45.0, 45.0, 90.0, 50.0], rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(arm.lower_limits_rad, -arm.upper_limits_rad, rtol=0, atol=0)
    masses_mj = {model.body(i).name: float(model.body_mass[i]) for i in range(1, model.nbody)}
    assert masses_mj.keys() == arm.link_masses_kg.keys()
    for name, mass in masses_mj.items():
        assert arm.link_masses_kg[name] == pytest.approx(mass, abs=1e-12), name
    assert arm.total_mass_kg == pytest.approx(float(model.body_mass.sum()), abs=1e-12)
    # Geoms are for pictures only: nothing may collide.
    assert np.all(model.geom_contype == 0)
    assert np.all(model.geom_conaffinity == 0)


def test_mujoco_and_pinocchio_agree_at_random_configurations(
    arm: ArmModel, mj: tuple[mujoco.MjModel, mujoco.MjData]
) -> None:
    worst: dict[str, float] = {}
    for q, v in zip(random_configs(arm), random_velocities(), strict=True):
        ref = mujoco_terms(mj, q, v)
        ours = {
            "gravity": arm.gravity(q),
            "mass_matrix": arm.mass_matrix(q),
            "jacobian_position": arm.jacobian_position(q),
            "position_ee_in_base": arm.position_ee_in_base(q),
            "coriolis": arm.coriolis(q, v),
        }
        quantities = arm.evaluate(q, v)
        for key, expected in ref.items():
            for label, value in ((key, ours[key]), (f"evaluate.{key}", getattr(quantities, key))):
                assert value.shape == expected.shape, label
                err = float(np.max(np.abs(value - expected)))
                worst[label] = max(worst.get(label, 0.0), err)
    assert worst, "no configuration was compared"
    bad = {k: e for k, e in worst.items() if not e <= AGREE_TOL}
    assert not bad, f"MuJoCo and pinocchio disagree beyond {AGREE_TOL}: {bad}"


# --------------------------------------------------------------------------- conventions


def test_hanging_pose_and_sign_conventions(arm: ArmModel) -> None:
    q0 = np.zeros(4)
    np.testing.assert_allclose(
        arm.position_ee_in_base(q0), [0.0, 0.0, -ARM_LENGTH_M], rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(arm.gravity(q0), np.zeros(4), rtol=0, atol=1e-12)
    step = np.deg2rad(5.0)
    x0 = arm.position_ee_in_base(q0)
    # positive flexion: hand forward (+x); positive abduction: hand outward (+y)
    assert arm.position_ee_in_base([step, 0, 0, 0])[0] > x0[0] + 0.05
    assert arm.position_ee_in_base([0, step, 0, 0])[1] > x0[1] + 0.05
    # negative elbow: forearm forward (+x); humeral rotation at a straight elbow: no motion,
    # with the elbow flexed forward positive humeral rotation turns the hand outward (+y)
    assert arm.position_ee_in_base([0, 0, 0, -step])[0] > x0[0] + 0.02
    np.testing.assert_allclose(arm.position_ee_in_base([0, 0, step, 0]), x0, rtol=0, atol=1e-12)
    assert arm.position_ee_in_base([0, 0, step, -0.8])[1] > 0.02


def test_gravity_torque_stretched_out_matches_hand_arithmetic(arm: ArmModel) -> None:
    masses = arm.link_masses_kg
    moment_kg_m = (
        masses["upper_arm"] * UPPER_ARM_M / 2
        + masses["forearm"] * (UPPER_ARM_M + FOREARM_M / 2)
        + masses["hand"] * ARM_LENGTH_M
    )
    expected = G * moment_kg_m
    # Arm horizontal forward (flexion 90°, outside the joint range, as a reference load).
    g_forward = arm.gravity([np.pi / 2, 0.0, 0.0, 0.0])
    assert g_forward[0] == pytest.approx(expected, abs=1e-9)
    # Arm horizontal sideways (abduction 90°).
    assert arm.gravity([0.0, np.pi / 2, 0.0, 0.0])[1] == pytest.approx(expected, abs=1e-9)
    # Of order of the ±3 A × 4.8 N·m/A ≈ 14 N·m drive range, so saturation is reachable.
    assert 8.0 < expected < 14.4


def test_neutral_pose(arm: ArmModel) -> None:
    q = arm.neutral_pose_rad
    np.testing.assert_allclose(np.rad2deg(q), [2.97, 45.0, 1.76, -43.65], rtol=0, atol=1e-12)
    assert np.all(q >= arm.lower_limits_rad)
    assert np.all(q <= arm.upper_limits_rad)
    assert q[1] == arm.upper_limits_rad[1]  # published abduction sits on its upper limit
    assert arm.joint_names == (
        "shoulder_flexion",
        "shoulder_abduction",
        "humeral_rotation",
        "elbow_flexion",
    )
    assert arm.nq == 4


# --------------------------------------------------------------------------- finite differences


def central_difference(
    f: Callable[[FloatArray], FloatArray], q: FloatArray, h: float
) -> FloatArray:
    """Columns d f / d q_j by central differences; shape f(q).shape + (len(q),)."""
    cols = []
    for j in range(q.size):
        dq = np.zeros_like(q)
        dq[j] = h
        cols.append((f(q + dq) - f(q - dq)) / (2.0 * h))
    return np.stack(cols, axis=-1)


def test_jacobian_matches_finite_differences_of_position(arm: ArmModel) -> None:
    for q in random_configs(arm, 30):
        fd = central_difference(arm.position_ee_in_base, q, 1e-6)
        np.testing.assert_allclose(arm.jacobian_position(q), fd, rtol=0, atol=1e-8)


def test_gravity_derivative_matches_finite_differences_of_gravity(arm: ArmModel) -> None:
    for q in random_configs(arm, 30):
        fd = central_difference(arm.gravity, q, 1e-6)
        np.testing.assert_allclose(arm.gravity_derivative(q), fd, rtol=0, atol=1e-6)


def test_jdot_qdot_matches_finite_differences_of_jacobian_along_v(arm: ArmModel) -> None:
    h = 1e-6
    for q, v in zip(random_configs(arm, 30), random_velocities(30), strict=True):
        fd = (arm.jacobian_position(q + h * v) - arm.jacobian_position(q - h * v)) @ v / (2 * h)
        np.testing.assert_allclose(arm.jdot_qdot(q, v), fd, rtol=0, atol=1e-7)
        np.testing.assert_allclose(arm.evaluate(q, v).jdot_qdot, fd, rtol=0, atol=1e-7)


# --------------------------------------------------------------------------- eq. (2)


def test_cartesian_inertia_and_dynamically_consistent_inverse(arm: ArmModel) -> None:
    for q in well_conditioned_configs(arm):
        jac = arm.jacobian_position(q)
        mass = arm.mass_matrix(q)
        a = arm.cartesian_inertia(q)
        jbar = arm.dynamically_consistent_inverse(q)
        assert a.shape == (3, 3)
        assert jbar.shape == (4, 3)
        np.testing.assert_array_equal(a, a.T)
        assert np.min(np.linalg.eigvalsh(a)) > 0.0
        np.testing.assert_allclose(jac @ jbar, np.eye(3), rtol=0, atol=1e-9)
        # Against a plain numpy evaluation of eq. (2).
        minv = np.linalg.inv(mass)
        a_ref = np.linalg.inv(jac @ minv @ jac.T)
        scale = np.max(np.abs(a_ref))
        np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(jbar, minv @ jac.T @ a_ref, rtol=0, atol=1e-10 * scale)
        # J̄ is the M-weighted pseudo-inverse: the null-space projector is M-orthogonal.
        null = np.eye(4) - jbar @ jac
        np.testing.assert_allclose(jac @ null, np.zeros((3, 4)), rtol=0, atol=1e-9)


def test_mass_matrix_is_symmetric_positive_definite_with_armature(
    arm: ArmModel, mj: tuple[mujoco.MjModel, mujoco.MjData]
) -> None:
    armature = mj[0].dof_armature
    assert np.all(armature > 0.0)
    for q in random_configs(arm, 20):
        mass = arm.mass_matrix(q)
        np.testing.assert_array_equal(mass, mass.T)
        assert np.min(np.linalg.eigvalsh(mass)) > 0.0
        assert np.all(np.diag(mass) > armature)


def test_singular_configuration_raises_typed_error(arm: ArmModel) -> None:
    q = np.array([0.3, 0.2, -0.4, 0.0])  # elbow straight: J has rank 2
    with pytest.raises(SingularConfigurationError) as info:
        arm.cartesian_inertia(q)
    np.testing.assert_array_equal(info.value.q_rad, q)
    with pytest.raises(SingularConfigurationError):
        arm.evaluate(q, np.zeros(4))
    with pytest.raises(SingularConfigurationError):
        arm.dynamically_consistent_inverse(q)
    # Close to, but not at, the singularity the inverse still exists and is exact.
    q[3] = np.deg2rad(-0.5)
    quantities = arm.evaluate(q, np.zeros(4))
    np.testing.assert_allclose(
        quantities.jacobian_position @ quantities.dynamically_consistent_inverse,
        np.eye(3),
        rtol=0,
        atol=1e-7,
    )


# --------------------------------------------------------------------------- API behaviour


def test_evaluate_matches_the_individual_methods(arm: ArmModel) -> None:
    for q, v in zip(well_conditioned_configs(arm, 20), random_velocities(20), strict=True):
        quantities = arm.evaluate(q, v)
        assert isinstance(quantities, ArmQuantities)
        expected = {
            "position_ee_in_base": arm.position_ee_in_base(q),
            "jacobian_position": arm.jacobian_position(q),
            "jdot_qdot": arm.jdot_qdot(q, v),
            "mass_matrix": arm.mass_matrix(q),
            "gravity": arm.gravity(q),
            "coriolis": arm.coriolis(q, v),
            "cartesian_inertia": arm.cartesian_inertia(q),
            "dynamically_consistent_inverse": arm.dynamically_consistent_inverse(q),
        }
        for key, value in expected.items():
            np.testing.assert_allclose(
                getattr(quantities, key), value, rtol=1e-12, atol=1e-12, err_msg=key
            )


def test_results_are_copies_not_views(arm: ArmModel) -> None:
    q = arm.neutral_pose_rad
    v = np.array([0.3, -0.2, 0.5, 0.1])
    first = arm.evaluate(q, v)
    kept = {name: getattr(first, name).copy() for name in ArmQuantities.__dataclass_fields__}
    second = arm.evaluate(q + 0.1, -v)
    for name, value in kept.items():
        np.testing.assert_array_equal(getattr(first, name), value, err_msg=name)
        assert not np.shares_memory(getattr(first, name), getattr(second, name)), name
    g = arm.gravity(q)
    g[:] = 0.0
    assert np.any(arm.gravity(q) != 0.0)
    limits = arm.upper_limits_rad
    limits[:] = 0.0
    assert np.all(arm.upper_limits_rad > 0.0)
    with pytest.raises(AttributeError):
        first.gravity = g  # type: ignore[misc]


def test_wrong_shapes_are_refused(arm: ArmModel) -> None:
    with pytest.raises(ValueError, match=r"q must have shape \(4,\)"):
        arm.gravity(np.zeros(3))
    with pytest.raises(ValueError, match=r"v must have shape \(4,\)"):
        arm.evaluate(np.zeros(4), np.zeros((4, 1)))


# --------------------------------------------------------------------------- bad files


def test_missing_file_raises_model_error(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_arm.xml"
    with pytest.raises(ModelError, match=re.escape("no_such_arm.xml")) as info:
        ArmModel.from_mjcf(missing)
    assert "not found" in str(info.value)


def _without_joint(name: str) -> Callable[[str], str]:
    def mutate(text: str) -> str:
        out, n = re.subn(rf'<joint name="{name}".*?/>', "", text, flags=re.DOTALL)
        assert n == 1
        return out

    return mutate


def _replace(old: str, new: str) -> Callable[[str], str]:
    def mutate(text: str) -> str:
        assert old in text
        return text.replace(old, new)

    return mutate


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        pytest.param(_without_joint("humeral_rotation"), "expected exactly the joints", id="3dof"),
        pytest.param(
            _replace('name="elbow_flexion"', 'name="elbow"'),
            "expected exactly the joints",
            id="renamed",
        ),
        pytest.param(
            _replace(
                '<site name="end_effector"',
                '<joint name="wrist" axis="1 0 0" range="-10 10"/><site name="end_effector"',
            ),
            "expected exactly the joints",
            id="5dof",
        ),
        pytest.param(
            _replace('name="elbow_flexion" axis', 'name="elbow_flexion" type="slide" axis'),
            "1-DOF hinge",
            id="slide",
        ),
        pytest.param(
            _replace('<site name="end_effector"', '<site name="tool"'),
            "end_effector",
            id="no-site",
        ),
        pytest.param(_replace("<worldbody>", "<worldbody"), "cannot build", id="bad-xml"),
    ],
)
def test_wrong_model_raises_model_error(
    tmp_path: Path, mutate: Callable[[str], str], message: str
) -> None:
    path = tmp_path / "arm.xml"
    path.write_text(mutate(ARM_MODEL_PATH.read_text(encoding="utf-8")), encoding="utf-8")
    with pytest.raises(ModelError, match=re.escape(message)) as info:
        ArmModel.from_mjcf(path)
    assert str(path) in str(info.value)


# --------------------------------------------------------------------------- purity


def test_model_package_imports_no_edge_libraries() -> None:
    code = (
        "import berthil.model, sys; "
        "print([m for m in ('mujoco', 'can', 'zenoh', 'mcap') if m in sys.modules])"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        env={"PYTHONPATH": str(REPO_ROOT), "PATH": "/usr/bin:/bin"},
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_mass_matrix_mirroring_fallback_for_upper_triangle_only_crba() -> None:
    # pinocchio < 4 leaves the lower triangle of data.M stale; the fallback mirrors it.
    from berthil.model.arm import _symmetric_from_upper

    upper = np.triu(np.arange(1.0, 17.0).reshape(4, 4))
    stale = upper + np.tril(np.full((4, 4), -99.0), -1)
    mirrored = _symmetric_from_upper(stale)
    np.testing.assert_array_equal(mirrored, upper + np.triu(upper, 1).T)
    assert stale[1, 0] == -99.0  # input untouched
