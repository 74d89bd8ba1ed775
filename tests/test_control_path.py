"""Reference trajectories (analytic derivatives, continuity) and the path check that
refuses an experiment whose path would leave the joint-limit margin."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from berthil.config import load_config
from berthil.control.path import (
    CompliantPath,
    PathLimitError,
    PathUnreachableError,
    check_experiment,
    check_experiment_pushes,
    posture_ik,
)
from berthil.control.posture import PostureParams, posture_potential_gradient
from berthil.control.reference_model import ReferenceModel
from berthil.control.trajectory import (
    CircleXZTrajectory,
    HoldTrajectory,
    trajectory_from_config,
)
from berthil.emulator.world import World
from berthil.model import ArmModel
from berthil.paths import CONFIG_DIR

START = [0.275, 0.388, -0.364]
CENTRE = [0.205, 0.46, -0.355]


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


def circle() -> CircleXZTrajectory:
    return CircleXZTrajectory(START, CENTRE, 0.03, 0.2, approach_s=3.0, spin_up_s=1.0)


@pytest.mark.parametrize("make", [circle, lambda: HoldTrajectory(START, CENTRE, 2.0)])
def test_derivatives_are_the_derivatives_of_the_path(make: object) -> None:
    traj = make()  # type: ignore[operator]
    h = 1e-5
    for t in np.linspace(0.01, 12.0, 97):
        _, xd, xdd = (np.array(a) for a in traj.sample(t))
        xp, xdp, _ = (np.array(a) for a in traj.sample(t + h))
        xm, xdm, _ = (np.array(a) for a in traj.sample(t - h))
        np.testing.assert_allclose(xd, (xp - xm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(xdd, (xdp - xdm) / (2 * h), atol=1e-6)


def test_circle_starts_at_the_hand_and_never_jumps() -> None:
    traj = circle()
    x, xd, xdd = traj.sample(0.0)
    assert x == START and xd == [0.0] * 3 and xdd == [0.0] * 3
    for t_switch in (3.0, 4.0):  # end of the approach, end of the spin-up
        before = [np.array(a) for a in traj.sample(t_switch - 1e-9)]
        after = [np.array(a) for a in traj.sample(t_switch + 1e-9)]
        for b, a in zip(before, after, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_circle_is_the_fig4_circle_once_spun_up() -> None:
    traj = circle()
    period = 1.0 / 0.2
    for t in np.linspace(4.0, 4.0 + period, 50):
        x = np.array(traj.sample(t)[0])
        assert x[1] == CENTRE[1]  # constant y
        assert math.hypot(x[0] - CENTRE[0], x[2] - CENTRE[2]) == pytest.approx(0.03)
        np.testing.assert_allclose(traj.sample(t + period)[0], x, atol=1e-12)
    # cosine in x, sine in z: a quarter turn after θ = θ0 moves from +x to +z of the centre
    theta0 = traj.phase(4.0)[0]
    speed = 2 * math.pi * 0.2
    t_plus_x = 4.0 + (2 * math.pi - theta0 % (2 * math.pi)) / speed
    np.testing.assert_allclose(traj.sample(t_plus_x)[0], [CENTRE[0] + 0.03, *CENTRE[1:]], atol=1e-9)
    np.testing.assert_allclose(
        traj.sample(t_plus_x + period / 4)[0], [CENTRE[0], CENTRE[1], CENTRE[2] + 0.03], atol=1e-9
    )


def test_trajectory_from_config_hold_at_the_start_position() -> None:
    cfg = load_config(
        overrides=["controller.trajectory.kind=hold", "controller.trajectory.center_in_base_m=null"]
    )
    traj = trajectory_from_config(cfg.controller.trajectory, START)
    assert traj.sample(100.0) == (START, [0.0] * 3, [0.0] * 3)


def test_circle_without_a_centre_is_refused_at_load() -> None:
    from berthil.errors import ConfigError

    with pytest.raises(ConfigError, match="center_in_base_m"):
        load_config(overrides=["controller.trajectory.center_in_base_m=null"])


# --------------------------------------------------------------------------- the path check


def test_posture_ik_finds_the_settled_posture(arm: ArmModel) -> None:
    cfg = load_config()
    posture = PostureParams.from_config(
        cfg.controller.posture, arm.lower_limits_rad, arm.upper_limits_rad
    )
    q0 = arm.neutral_pose_rad
    target = arm.position_ee_in_base(q0)
    q, residual = posture_ik(arm, target, q0, posture, max_iterations=200)
    assert residual < 1e-9
    # null-space balance Nᵀ∇Φ = 0 ⇔ ∇Φ in the row space of J
    grad = posture_potential_gradient(q, arm.gravity(q), arm.gravity_derivative(q), posture)
    jac = arm.jacobian_position(q)
    in_rows = jac.T @ np.linalg.lstsq(jac.T, grad, rcond=None)[0]
    assert np.linalg.norm(grad - in_rows) < 1e-6 * np.linalg.norm(grad)
    assert np.max(np.abs(q - q0)) > math.radians(10.0)  # it moved the self-motion a lot


def test_default_experiment_keeps_every_joint_three_degrees_inside(arm: ArmModel) -> None:
    report = check_experiment(load_config(), arm)
    assert np.all(report.margin_rad >= math.radians(3.0))
    assert report.q_rad.shape == (len(report.times_s), 4)
    assert report.times_s[-1] >= 3.0 + 1.0 + 5.0  # approach, spin-up and one whole turn


def test_a_circle_too_close_to_the_shoulder_is_refused_naming_joint_and_time(
    arm: ArmModel,
) -> None:
    # centred on the neutral position: the near side needs the elbow beyond -47°
    cfg = load_config(overrides=["controller.trajectory.center_in_base_m=[0.275, 0.3885, -0.3636]"])
    with pytest.raises(PathLimitError) as info:
        check_experiment(cfg, arm)
    err = info.value
    assert err.joint_name == "elbow_flexion"
    assert 3.0 < err.time_s < 9.0
    assert err.margin_rad < math.radians(3.0)
    assert "elbow_flexion" in str(err) and f"t = {err.time_s:.2f} s" in str(err)


def test_the_margin_is_the_configured_one(arm: ArmModel) -> None:
    # this circle comes about 2° from the elbow limit
    centre = "controller.trajectory.center_in_base_m=[0.25, 0.40, -0.39]"
    with pytest.raises(PathLimitError, match="elbow_flexion"):
        check_experiment(load_config(overrides=[centre]), arm)
    cfg = load_config(overrides=[centre, "controller.trajectory.path_margin_deg=1.0"])
    report = check_experiment(cfg, arm)
    assert math.radians(1.0) <= report.margin_rad[3] < math.radians(3.0)


def test_an_unreachable_path_is_refused(arm: ArmModel) -> None:
    far = "controller.trajectory.center_in_base_m=[1.0, 0.46, -0.355]"  # 1 m from the shoulder
    cfg = load_config(overrides=[far, "controller.trajectory.path_margin_deg=0.0"])
    with pytest.raises(PathUnreachableError, match="unreachable at t ="):
        check_experiment(cfg, arm)


EXPERIMENTS = sorted((CONFIG_DIR / "experiments").glob("*.yaml"))


@pytest.mark.parametrize("layer", EXPERIMENTS, ids=lambda p: p.name)
def test_every_shipped_experiment_passes_the_path_check(arm: ArmModel, layer: Path) -> None:
    report = check_experiment(load_config([layer]), arm)
    margin = load_config([layer]).controller.trajectory.path_margin_deg
    assert np.all(report.margin_rad >= math.radians(margin))


# ---------------------------------------------------------------------- scripted forces

FIG5 = CONFIG_DIR / "experiments" / "push_fig5.yaml"


def step_script(start_s: float, end_s: float, force_n: list[float]):  # type: ignore[no-untyped-def]
    def force(t_s: float) -> list[float]:
        return force_n if start_s <= t_s < end_s else [0.0, 0.0, 0.0]

    return force


def test_the_compliant_path_yields_along_the_force_by_f_over_k() -> None:
    cfg = load_config([FIG5])  # K_s = 10, 20, 10 N/m
    hold = HoldTrajectory(START, CENTRE, approach_s=2.0)
    path = CompliantPath(
        hold,
        ReferenceModel.from_config(cfg.controller.reference, 0.002),
        step_script(5.0, 60.0, [0.3, -0.6, 0.15]),
        60.0,
    )
    assert path.check_horizon_s == 60.0
    before = np.array(path.sample(4.9)[0])
    np.testing.assert_allclose(before, CENTRE, atol=1e-12)  # nothing before the push
    settled = np.array(path.sample(59.0)[0]) - CENTRE
    np.testing.assert_allclose(settled, [0.03, -0.03, 0.015], rtol=0.01)  # F / K_s, eq. (8)


def test_without_forces_the_compliant_path_is_the_reference_path() -> None:
    cfg = load_config()
    hold = HoldTrajectory(START, CENTRE, approach_s=2.0)
    path = CompliantPath(
        hold,
        ReferenceModel.from_config(cfg.controller.reference, 0.002),
        lambda t: (0.0, 0.0, 0.0),
        60.0,
    )
    assert path.check_horizon_s == hold.check_horizon_s  # nothing to check past the approach
    assert path.sample(1.0) == hold.sample(1.0)


def test_a_push_too_large_for_the_workspace_is_predicted_naming_joint_time_and_x_d(
    arm: ArmModel,
) -> None:
    cfg = load_config([FIG5])
    # 1.6 N along -y against K_s,y = 20 N/m: 8 cm, where the workspace leaves ~3 cm
    err = check_experiment_pushes(cfg, arm, step_script(18.0, 30.0, [0.0, -1.6, 0.0]))
    assert isinstance(err, PathLimitError)
    assert 18.0 < err.time_s < 30.0 and err.margin_rad < 0.0  # at (past) a limit
    assert "X_d" in str(err) and f"t = {err.time_s:.2f} s" in str(err)
    assert err.position_in_base_m[1] < CENTRE[1] - 0.02  # where the push had moved the hand
    # the shipped pushes (3 cm) and a 4 cm one that runs well (K_s,y = 15) are not flagged
    assert check_experiment_pushes(cfg, arm, step_script(18.0, 30.0, [0.0, -0.6, 0.0])) is None
    softer = load_config([FIG5], overrides=["controller.reference.stiffness_n_per_m=[8,15,8]"])
    assert (
        check_experiment_pushes(softer, arm, World(softer.emulator.world).scripted_force_on_hand_n)
        is None
    )
