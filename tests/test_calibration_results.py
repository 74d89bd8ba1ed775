"""Result files: round trip, what the controller loads, and every refusal names its command."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
import yaml
from calibration_helpers import TRUE_OFFSET, TRUE_SCALE, fit_settings, synthetic_readings

from berthil.calibration import (
    AXIAL,
    MONOMIAL,
    CalibrationFileError,
    GravityRegressor,
    PoseSelectionSettings,
    ResultPaths,
    batch_least_squares,
    fit_bridges,
    load_bridge_calibration,
    load_calibration,
    load_gravity_parameters,
    select_calibration_poses,
)
from berthil.calibration.derivation import random_poses
from berthil.calibration.results import (
    GravityFitSummary,
    bridge_record_from_fit,
    gravity_record,
    write_bridge_calibration,
    write_gravity_parameters,
)
from berthil.config import load_config
from berthil.drives import DriveSet
from berthil.errors import ConfigError
from berthil.model import ArmModel

T0 = datetime(2026, 12, 13, 12, 0, 0, tzinfo=timezone.utc)


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


def _write_both(arm: ArmModel, directory: Path, seed: int = 1, regressor=AXIAL):
    cfg = load_config().calibration
    poses = select_calibration_poses(arm, PoseSelectionSettings.from_config(cfg, DriveSet.load()))
    fit = fit_bridges(
        synthetic_readings(arm, poses.poses_rad, cfg.weights_kg, seed=seed), arm, fit_settings()
    )
    bridge = bridge_record_from_fit(
        fit, robot=arm.robot_name, created_utc=T0, emulator_seed=seed, weights_kg=cfg.weights_kg
    )
    paths = ResultPaths(directory)
    write_bridge_calibration(paths.bridge_calibration, bridge)
    q = random_poses(arm, 200, seed)
    w = regressor.evaluate_many(q)
    batch = batch_least_squares(w, np.stack([arm.gravity(x) for x in q]))
    summary = GravityFitSummary(
        n_samples=200,
        rank=batch.conditioning.rank,
        condition_number=batch.conditioning.condition_number,
        forgetting_factor=1.0,
        residual_rms_n_m=tuple(batch.residual_rms_n_m.tolist()),
        n_validation_poses=0,
        validation_rms_n_m=(0.0,) * 4,
        validation_relative_rms=(0.0,) * 4,
    )
    gravity = gravity_record(
        phi=batch.parameters,
        phi_standard_error=batch.standard_errors,
        regressor=regressor,
        calibration=bridge,
        created_utc=T0,
        emulator_seed=seed,
        fit=summary,
    )
    write_gravity_parameters(paths.gravity_parameters, gravity)
    return paths, bridge, gravity


def test_round_trip_and_what_the_controller_loads(arm: ArmModel, tmp_path: Path) -> None:
    paths, bridge, gravity = _write_both(arm, tmp_path)
    raw = yaml.safe_load(paths.bridge_calibration.read_text())
    assert raw["schema_version"] == 2 and raw["robot"] == "bert2_left_arm"
    assert raw["created_utc"] == "2026-12-13T12:00:00Z"  # a string, not a YAML timestamp
    assert raw["source"] == {"emulator_seed": 1, "emulator_plant_id": None}
    assert list(raw["joints"]) == list(arm.joint_names)
    assert set(raw["joints"]["humeral_rotation"]) >= {"scale_counts_per_n_m", "offset_counts"}
    loaded = load_bridge_calibration(
        paths.bridge_calibration, robot=arm.robot_name, joint_names=arm.joint_names
    )
    assert loaded.calibration_id == bridge.calibration_id
    assert np.array_equal(loaded.scale_counts_per_n_m, bridge.scale_counts_per_n_m)
    assert np.allclose(loaded.scale_counts_per_n_m, TRUE_SCALE, rtol=1e-3)
    assert np.allclose(loaded.offset_counts, TRUE_OFFSET, atol=3.0)
    # counts → N·m and back
    tau = np.array([1.0, -2.0, 0.5, 3.0])
    assert np.allclose(loaded.counts_to_torque_n_m(loaded.torque_n_m_to_counts(tau)), tau)
    g = load_gravity_parameters(paths.gravity_parameters, calibration=loaded)
    assert np.array_equal(g.phi, gravity.phi) and g.regressor.terms == AXIAL.term_names
    cfg = load_config(overrides=[f"calibration.results_dir={tmp_path}"]).calibration
    assert ResultPaths.from_config(cfg).directory == tmp_path
    both = load_calibration(cfg, robot=arm.robot_name, joint_names=arm.joint_names)
    q = np.deg2rad([10.0, 20.0, -30.0, -40.0])
    assert np.allclose(both.estimator.gravity_torque_n_m(q), arm.gravity(q), atol=1e-9)
    counts = both.bridge.torque_n_m_to_counts(arm.gravity(q))
    assert np.allclose(both.estimator.measured_torque_n_m(counts), arm.gravity(q))
    assert np.allclose(both.bridge.counts_to_torque_n_m(counts), arm.gravity(q))
    est = both.estimator.estimate(q, counts, arm.jacobian_position(q))
    assert np.allclose(est.f_ext_n, 0.0, atol=1e-6)


def _rewrite(path: Path, **changes) -> None:
    data = yaml.safe_load(path.read_text())
    for dotted, value in changes.items():
        node = data
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    path.write_text(yaml.safe_dump(data, sort_keys=False))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"schema_version": 1}, "schema version 1"),
        ({"robot": "bert2_right_arm"}, "written for robot 'bert2_right_arm'"),
        ({"kind": "something"}, "kind 'something'"),
        ({"joints__shoulder_flexion__offset_counts": 0.0}, "edited after it was written"),
        ({"joints__elbow_flexion__scale_counts_per_n_m": "large"}, "expected a number"),
    ],
)
def test_bridge_file_refusals_name_berthil_calibrate(
    arm: ArmModel, tmp_path: Path, change: dict, match: str
) -> None:
    paths, _, _ = _write_both(arm, tmp_path)
    _rewrite(paths.bridge_calibration, **change)
    with pytest.raises(CalibrationFileError, match=match) as info:
        load_bridge_calibration(
            paths.bridge_calibration, robot=arm.robot_name, joint_names=arm.joint_names
        )
    assert info.value.command == "berthil calibrate"
    assert "run `berthil calibrate`" in str(info.value)


def test_missing_files_and_other_joints_are_refused(arm: ArmModel, tmp_path: Path) -> None:
    cfg = load_config(overrides=[f"calibration.results_dir={tmp_path}"]).calibration
    with pytest.raises(
        CalibrationFileError, match=r"no bridge calibration file.*berthil calibrate"
    ):
        load_calibration(cfg, robot=arm.robot_name, joint_names=arm.joint_names)
    paths, _, _ = _write_both(arm, tmp_path)
    paths.gravity_parameters.unlink()
    with pytest.raises(CalibrationFileError, match=r"no gravity parameters file.*berthil identify"):
        load_calibration(cfg, robot=arm.robot_name, joint_names=arm.joint_names)
    with pytest.raises(CalibrationFileError, match="the model has"):
        load_bridge_calibration(
            paths.bridge_calibration, robot=arm.robot_name, joint_names=arm.joint_names[::-1]
        )
    paths.bridge_calibration.write_text("joints: [unclosed\n")
    with pytest.raises(CalibrationFileError, match="invalid YAML"):
        load_calibration(cfg, robot=arm.robot_name, joint_names=arm.joint_names)


def test_phi_of_another_calibration_is_refused_with_berthil_identify(
    arm: ArmModel, tmp_path: Path
) -> None:
    paths, old_bridge, _ = _write_both(arm, tmp_path, seed=1)
    newer, _, _ = _write_both(arm, tmp_path / "newer", seed=2)
    current = load_bridge_calibration(
        newer.bridge_calibration, robot=arm.robot_name, joint_names=arm.joint_names
    )
    with pytest.raises(CalibrationFileError) as info:
        load_gravity_parameters(paths.gravity_parameters, calibration=current)
    msg = str(info.value)
    assert info.value.command == "berthil identify"
    assert old_bridge.calibration_id in msg and current.calibration_id in msg


def test_phi_of_another_regressor_is_refused(arm: ArmModel, tmp_path: Path) -> None:
    paths, bridge, _ = _write_both(arm, tmp_path, regressor=MONOMIAL)
    loaded = load_gravity_parameters(paths.gravity_parameters, calibration=bridge)
    assert loaded.gravity_regressor() is MONOMIAL
    # files written by a berthil whose basis of the same name had other terms, or by one
    # with a basis this berthil does not know
    older = GravityRegressor("monomial", MONOMIAL.terms[1:-1])
    unknown = GravityRegressor("cubic", AXIAL.terms[:-1])
    for regressor, match in ((older, "has terms"), (unknown, "unknown gravity regressor")):
        _write_both(arm, tmp_path, regressor=regressor)
        with pytest.raises(CalibrationFileError, match=match) as info:
            load_gravity_parameters(paths.gravity_parameters, calibration=bridge)
        assert info.value.command == "berthil identify"


def test_an_edited_phi_is_refused(arm: ArmModel, tmp_path: Path) -> None:
    paths, bridge, _ = _write_both(arm, tmp_path)
    data = yaml.safe_load(paths.gravity_parameters.read_text())
    data["phi_n_m"]["elbow_flexion"][5] *= 1.01
    paths.gravity_parameters.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(CalibrationFileError, match="edited after it was written"):
        load_gravity_parameters(paths.gravity_parameters, calibration=bridge)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        (
            "calibration.poses.margin_deg=1.0",
            r"calibration.poses.margin_deg: value 1.0 out of range",
        ),
        ("calibration.identification.regressor=cubic", "must be one of 'axial', 'monomial'"),
        ("calibration.identification.rls_forgetting_factor=1.2", "must be > 0.0 and <= 1.0"),
        ("calibration.external_force.dead_zone_n_m=[0.1, 0.1]", "exactly 4 elements"),
        ("calibration.weights_kg=[]", "at least one weight"),
        ("calibration.result_dir=x", "did you mean 'results_dir'"),
    ],
)
def test_bad_calibration_config_is_refused_with_its_key_path(override: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        load_config(overrides=[override])
