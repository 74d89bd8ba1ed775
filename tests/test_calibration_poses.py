"""Calibration poses: inside the limits, every joint loaded, within the torque limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from berthil.calibration import CalibrationError, PoseSelectionSettings, select_calibration_poses
from berthil.calibration.poses import torque_with_weights
from berthil.config import load_config
from berthil.drives import DriveSet
from berthil.model import ArmModel


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


@pytest.fixture(scope="module")
def settings() -> PoseSelectionSettings:
    return PoseSelectionSettings.from_config(load_config().calibration, DriveSet.load())


def test_default_poses_load_every_joint_inside_the_limits(
    arm: ArmModel, settings: PoseSelectionSettings
) -> None:
    cfg = load_config().calibration
    poses = select_calibration_poses(arm, settings)
    q = poses.poses_rad
    assert q.shape == (cfg.poses.count, 4)
    margin = np.deg2rad(cfg.poses.margin_deg) - 1e-12
    assert np.all(q >= arm.lower_limits_rad + margin)
    assert np.all(q <= arm.upper_limits_rad - margin)
    assert np.all(np.rad2deg(arm.upper_limits_rad - q) >= 3.0 - 1e-9)
    # every joint, humeral rotation included, sees a large change from the heaviest weight
    assert np.all(poses.torque_change_max_n_m > 3.0 * np.array(cfg.fit.excitation_warn_n_m))
    assert poses.torque_change_max_n_m[2] > 2.0  # humeral rotation [N·m]
    # the hold law can hold each pose with each weight
    limit = settings.torque_limit_fraction * np.array(settings.torque_limit_n_m)
    assert np.all(np.abs(poses.torque_n_m) <= limit)
    # distinct poses
    for i in range(q.shape[0]):
        for k in range(i):
            assert np.max(np.abs(q[i] - q[k])) > settings.min_separation_rad
    # the reported numbers are the model's
    for k in range(q.shape[0]):
        assert np.allclose(poses.torque_n_m[k], torque_with_weights(arm, q[k], cfg.weights_kg))
    report = poses.report()
    for name in arm.joint_names:
        assert name in report


def test_selection_is_deterministic_and_starts_near_the_start_pose(
    arm: ArmModel, settings: PoseSelectionSettings
) -> None:
    a = select_calibration_poses(arm, settings)
    b = select_calibration_poses(arm, settings)
    assert np.array_equal(a.poses_rad, b.poses_rad)
    start = a.poses_rad[-1]
    c = select_calibration_poses(arm, settings, start_q_rad=start)
    assert np.array_equal(c.poses_rad[0], start)
    assert {tuple(x) for x in c.poses_rad} == {tuple(x) for x in a.poses_rad}


def test_impossible_settings_are_refused(arm: ArmModel, settings: PoseSelectionSettings) -> None:
    with pytest.raises(CalibrationError, match="torque limit"):
        select_calibration_poses(arm, dataclasses.replace(settings, torque_limit_fraction=0.05))
    with pytest.raises(CalibrationError, match="apart"):
        select_calibration_poses(
            arm, dataclasses.replace(settings, n_poses=20, min_separation_rad=np.deg2rad(60.0))
        )
    with pytest.raises(CalibrationError, match="no range"):
        select_calibration_poses(arm, dataclasses.replace(settings, margin_rad=np.deg2rad(46.0)))
    with pytest.raises(CalibrationError, match="weight"):
        select_calibration_poses(arm, dataclasses.replace(settings, weights_kg=()))
