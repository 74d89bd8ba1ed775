"""Bridge scale and offset fit on synthetic held readings: accuracy, model error, refusals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from calibration_helpers import (
    TRUE_OFFSET,
    TRUE_SCALE,
    fit_settings,
    perturbed_model,
    synthetic_readings,
)

from berthil.calibration import (
    AXIAL,
    AllPosesAlikeError,
    BridgeFitSettings,
    BridgeSaturatedError,
    DegenerateDataError,
    HeldReading,
    JointNeverLoadedError,
    PoseSelectionSettings,
    StuckBridgeError,
    batch_least_squares,
    fit_bridges,
    select_calibration_poses,
)
from berthil.config import load_config
from berthil.drives import DriveSet
from berthil.model import ArmModel

WEIGHTS_KG = (0.5, 1.0, 2.0)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


@pytest.fixture(scope="module")
def poses(arm: ArmModel) -> np.ndarray:
    cfg = load_config().calibration
    return select_calibration_poses(
        arm, PoseSelectionSettings.from_config(cfg, DriveSet.load())
    ).poses_rad


@pytest.fixture(scope="module")
def settings() -> BridgeFitSettings:
    return fit_settings()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fit_recovers_scale_and_offset_within_their_standard_errors(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings, seed: int
) -> None:
    fit = fit_bridges(synthetic_readings(arm, poses, WEIGHTS_KG, seed=seed), arm, settings)
    assert fit.warnings == ()
    assert fit.n_poses == poses.shape[0]
    scale_err = fit.scale_counts_per_n_m - TRUE_SCALE
    offset_err = fit.offset_counts - TRUE_OFFSET
    assert np.all(np.abs(scale_err) / TRUE_SCALE < 2e-4)
    assert np.all(np.abs(offset_err) < 2.0)  # counts, of ±32767
    for j, se, oe in zip(fit.joints.values(), scale_err, offset_err, strict=True):
        assert abs(se) < 5.0 * j.scale_standard_error_counts_per_n_m + 1e-9, j
        assert abs(oe) < 5.0 * j.offset_standard_error_counts + 0.3, j  # + rounding bias
        assert j.scale_standard_error_counts_per_n_m > 0.0
        assert j.offset_residual_rms_counts < 1.0  # 2-count noise averaged over 100 samples
    # measured torque = model torque up to the noise
    assert np.max(np.abs(fit.measured_torque_n_m - fit.predicted_torque_n_m)) < 3e-3


def test_model_error_leaves_the_scale_and_shifts_the_offset_as_documented(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings
) -> None:
    plant = perturbed_model({3: 1.25, 4: 1.15})  # heavier upper arm and forearm than the model
    readings = synthetic_readings(plant, poses, WEIGHTS_KG, seed=4, noise_sigma_counts=0.0)
    fit = fit_bridges(readings, arm, settings)
    # the scale needs no mass parameter (the sag is zero here: same q loaded and unloaded)
    assert np.all(np.abs(fit.scale_counts_per_n_m / TRUE_SCALE - 1.0) < 1e-4)
    # the offset absorbs scale x the mean gravity error over the readings
    d_g = np.mean([plant.gravity(r.q_rad) - arm.gravity(r.q_rad) for r in readings], axis=0)
    assert np.allclose(fit.offset_counts, TRUE_OFFSET + TRUE_SCALE * d_g, atol=0.6)
    assert np.max(np.abs(d_g * TRUE_SCALE)) > 50.0  # a real shift, not noise
    # ... a constant per joint in the measured torque, which the constant term of W absorbs
    rng = np.random.default_rng(0)
    q = rng.uniform(arm.lower_limits_rad, arm.upper_limits_rad, size=(60, 4))
    counts = TRUE_OFFSET + TRUE_SCALE * np.stack([plant.gravity(x) for x in q])
    t_meas = (counts - fit.offset_counts) / fit.scale_counts_per_n_m
    w = AXIAL.evaluate_many(q)
    with_constant = batch_least_squares(w, t_meas)
    without = batch_least_squares(w[:, :-1], t_meas)
    assert np.max(with_constant.residual_rms_n_m) < 1e-4
    assert np.max(without.residual_rms_n_m) > 0.02
    assert np.allclose(with_constant.parameters[:, -1], -d_g, atol=1e-3)


def test_sag_under_the_load_is_accounted_for_by_the_model(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings
) -> None:
    readings = synthetic_readings(arm, poses, WEIGHTS_KG, seed=5, noise_sigma_counts=0.0)
    sagged = []
    for r in readings:
        if r.payload_mass_kg > 0.0:  # the loaded arm sits 0.5° lower in every joint
            q = r.q_rad - np.deg2rad(0.5) * np.sign(r.q_rad)
            tau = arm.gravity(q) - r.payload_mass_kg * (
                arm.jacobian_position(q).T @ arm.gravity_in_base_m_per_s2
            )
            r = dataclasses.replace(r, q_rad=q, bridge_counts=TRUE_OFFSET + TRUE_SCALE * tau)
        sagged.append(r)
    fit = fit_bridges(sagged, arm, settings)
    assert np.all(np.abs(fit.scale_counts_per_n_m / TRUE_SCALE - 1.0) < 1e-3)


def test_all_poses_alike_is_an_error_not_a_fit(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings
) -> None:
    same = np.tile(poses[0], (4, 1)) + np.deg2rad(0.5) * np.arange(4)[:, None]
    with pytest.raises(AllPosesAlikeError, match="only 1 distinct pose"):
        fit_bridges(synthetic_readings(arm, same, WEIGHTS_KG, seed=6), arm, settings)


def test_a_joint_never_loaded_is_named(arm: ArmModel, settings: BridgeFitSettings) -> None:
    # elbow straight: humeral rotation does not move the hand, the weights never load it
    poses = np.deg2rad(
        [[30.0, 20.0, 40.0, 0.0], [-30.0, 10.0, -60.0, 0.0], [10.0, -30.0, 0.0, 0.0]]
    )
    with pytest.raises(JointNeverLoadedError) as info:
        fit_bridges(synthetic_readings(arm, poses, WEIGHTS_KG, seed=7), arm, settings)
    assert info.value.joint == "humeral_rotation"
    assert "humeral_rotation" in str(info.value)


def test_a_stuck_bridge_is_named(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings
) -> None:
    readings = synthetic_readings(arm, poses, WEIGHTS_KG, seed=8)
    stuck = [
        dataclasses.replace(r, bridge_counts=np.where(np.arange(4) == 1, 1234.0, r.bridge_counts))
        for r in readings
    ]
    with pytest.raises(StuckBridgeError) as info:
        fit_bridges(stuck, arm, settings)
    assert info.value.joint == "shoulder_abduction"


def test_a_saturated_bridge_is_named(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings
) -> None:
    readings = synthetic_readings(arm, poses, WEIGHTS_KG, seed=9)
    counts = readings[3].bridge_counts.copy()
    counts[3] = 32767.0
    readings[3] = dataclasses.replace(readings[3], bridge_counts=counts)
    with pytest.raises(BridgeSaturatedError) as info:
        fit_bridges(readings, arm, settings)
    assert info.value.joint == "elbow_flexion"


def test_poorly_excited_joint_gets_a_typed_warning(
    arm: ArmModel, settings: BridgeFitSettings
) -> None:
    # elbow nearly straight: humeral rotation loaded by ~0.2 N·m only
    poses = np.deg2rad(
        [[40.0, 30.0, 60.0, -4.0], [-40.0, 20.0, -70.0, 5.0], [20.0, -30.0, 30.0, -6.0]]
    )
    fit = fit_bridges(synthetic_readings(arm, poses, WEIGHTS_KG, seed=10), arm, settings)
    assert [w.joint for w in fit.warnings] == ["humeral_rotation"]
    warning = fit.warnings[0]
    assert warning.torque_change_n_m < warning.threshold_n_m == settings.excitation_warn_n_m[2]
    assert "humeral_rotation" in warning.message


def test_other_degenerate_inputs_are_refused(
    arm: ArmModel, poses: np.ndarray, settings: BridgeFitSettings
) -> None:
    readings = synthetic_readings(arm, poses, WEIGHTS_KG, seed=11)
    with pytest.raises(DegenerateDataError, match="no held readings"):
        fit_bridges([], arm, settings)
    no_ref = [r for r in readings if not (r.pose_index == 2 and r.payload_mass_kg == 0.0)]
    with pytest.raises(DegenerateDataError, match=r"pose\(s\) \[2\] have no unloaded reading"):
        fit_bridges(no_ref, arm, settings)
    unloaded = [r for r in readings if r.payload_mass_kg == 0.0]
    with pytest.raises(DegenerateDataError, match="no reading with a weight"):
        fit_bridges(unloaded, arm, settings)
    flipped = [
        dataclasses.replace(r, bridge_counts=-r.bridge_counts) for r in readings
    ]  # every bridge wired backwards
    with pytest.raises(DegenerateDataError, match="not positive") as info:
        fit_bridges(flipped, arm, settings)
    assert info.value.joint == "shoulder_flexion"


def test_held_reading_averages_a_window_and_checks_shapes() -> None:
    q = np.array([[0.1, 0.2, 0.3, 0.4], [0.3, 0.2, 0.1, 0.0]])
    c = np.array([[10.0, 20.0, 30.0, 40.0], [12.0, 20.0, 34.0, 40.0]])
    r = HeldReading.from_samples(3, 0.5, q, c)
    assert r.n_samples == 2 and r.pose_index == 3 and r.payload_mass_kg == 0.5
    assert np.allclose(r.q_rad, [0.2, 0.2, 0.2, 0.2])
    assert np.allclose(r.bridge_counts, [11.0, 20.0, 32.0, 40.0])
    assert np.allclose(r.bridge_counts_std, [np.sqrt(2.0), 0.0, np.sqrt(8.0), 0.0])
    with pytest.raises(ValueError, match="shape"):
        HeldReading.from_samples(0, 0.0, q[:, :3], c)
