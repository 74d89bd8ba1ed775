"""The result files the controller loads: the bridge calibration and φ of eq. (19).

Both are YAML with a schema version, the robot's name, the date (UTC), where the data
came from (``source``: against the emulator its seed and :func:`emulated_plant_id`, both
null on the real robot), the
numbers with their standard errors and a fit summary. Default location
``results/`` under the repository root (``calibration.results_dir``, gitignored)::

    results/bridge_calibration.yaml      berthil calibrate
    results/bridge_calibration.png
    results/gravity_parameters.yaml      berthil identify
    results/gravity_identification.png

``bridge_calibration.yaml``::

    schema_version: 2
    kind: bridge_calibration
    robot: bert2_left_arm
    created_utc: '2026-12-13T12:00:00Z'
    calibration_id: 9c1e...          # content hash: φ files name the calibration they used
    source: {emulator_seed: 7, emulator_plant_id: 3f0a...}
    joints:
      shoulder_flexion:
        scale_counts_per_n_m: 672.4
        scale_standard_error_counts_per_n_m: 0.03
        offset_counts: -120.3
        offset_standard_error_counts: 0.2
        ...
    fit: {n_poses: 6, n_readings: 24, weights_kg: [0.5, 1.0, 2.0], warnings: []}

``gravity_parameters.yaml`` has the same header, ``calibration_id`` of the bridge
calibration its torques were measured with, the regressor (name and term names), φ
per joint (``phi_n_m.<joint>``: one number per term, N·m) with standard errors, and the
fit and validation summary.

Loading refuses — with a :class:`~berthil.calibration.errors.CalibrationFileError`
naming the file and the command to run — a missing or malformed file, another schema
version, another robot, other joints, a file edited after it was written (its content
hash no longer matches), a φ of another regressor than the code's, and a φ identified
with another calibration than the current one (``berthil identify`` after every
``berthil calibrate``). Against the emulator, a run that passes its
:func:`emulated_plant_id` to :func:`load_calibration` also refuses results made on
another emulated arm (another seed draws other bridge scales and offsets; another
``model_error`` is another gravity), so a run never controls one emulated arm with the
calibration of another.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from berthil.calibration.bridge import BridgeFit, JointBridgeFit
from berthil.calibration.errors import CalibrationFileError
from berthil.calibration.external import ExternalForceEstimator, ForceInverse
from berthil.calibration.regressor import GravityRegressor, regressor_by_name
from berthil.config.calibration_schema import CalibrationConfig, ExternalForceConfig
from berthil.config.emulator_schema import EmulatorConfig
from berthil.config.loader import read_yaml
from berthil.config.typed import convert, to_plain
from berthil.errors import BerthilError, ConfigError
from berthil.paths import resolve

FloatArray = npt.NDArray[np.float64]

SCHEMA_VERSION = 2
CALIBRATE_COMMAND = "berthil calibrate"
IDENTIFY_COMMAND = "berthil identify"
BRIDGE_KIND = "bridge_calibration"
GRAVITY_KIND = "gravity_parameters"


@dataclass(frozen=True, slots=True)
class ResultPaths:
    """Where the result files live (``calibration.results_dir``)."""

    directory: Path

    @classmethod
    def from_config(cls, config: CalibrationConfig) -> ResultPaths:
        """``calibration.results_dir``, relative paths from the repository root."""
        return cls(resolve(config.results_dir))

    @property
    def bridge_calibration(self) -> Path:
        return self.directory / "bridge_calibration.yaml"

    @property
    def bridge_plot(self) -> Path:
        return self.directory / "bridge_calibration.png"

    @property
    def gravity_parameters(self) -> Path:
        return self.directory / "gravity_parameters.yaml"

    @property
    def gravity_plot(self) -> Path:
        return self.directory / "gravity_identification.png"


# --------------------------------------------------------------------------- file schemas


@dataclass(frozen=True, slots=True)
class SourceRecord:
    """Where the data came from: against the emulator its seed and
    :func:`emulated_plant_id`; both null on the real robot."""

    emulator_seed: int | None
    emulator_plant_id: str | None


PLANT_DEFINING_KEYS = ("seed", "timestep_s", "drive", "model_error", "sensors")
"""The ``emulator`` config values that make one emulated arm differ from another for its
calibration (not the world, the faults or the run mode)."""


def emulated_plant_id(emulator: EmulatorConfig) -> str:
    """A short content hash of what defines an emulated arm (:data:`PLANT_DEFINING_KEYS`):
    the seed draws the true bridge scales, offsets and the noise, ``model_error`` sets the
    plant's masses, ``drive`` its friction."""
    plain = {key: to_plain(getattr(emulator, key)) for key in PLANT_DEFINING_KEYS}
    text = json.dumps(plain, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def check_emulated_source(source: SourceRecord, plant_id: str, path: Path, command: str) -> None:
    """Refuse a result file made on another emulated arm than ``plant_id``.

    Raises:
        CalibrationFileError: naming the file and ``command``.
    """
    if source.emulator_plant_id != plant_id:
        where = (
            "on the real robot"
            if source.emulator_seed is None
            else f"on another emulated arm (seed {source.emulator_seed},"
            f" plant {source.emulator_plant_id})"
        )
        raise CalibrationFileError(
            path, f"made {where}; this emulated arm is plant {plant_id}", command
        )


@dataclass(frozen=True, slots=True)
class BridgeFitSummary:
    n_poses: int
    n_readings: int
    weights_kg: tuple[float, ...]
    warnings: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class BridgeCalibrationRecord:
    """The content of ``bridge_calibration.yaml``; ``joints`` in the model's joint order."""

    schema_version: int
    kind: str
    robot: str
    created_utc: str
    calibration_id: str
    source: SourceRecord
    joints: dict[str, JointBridgeFit]
    fit: BridgeFitSummary

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.joints)

    @property
    def scale_counts_per_n_m(self) -> FloatArray:
        """Scales in joint order [counts/(N·m)], shape (4,)."""
        return np.array([j.scale_counts_per_n_m for j in self.joints.values()])

    @property
    def offset_counts(self) -> FloatArray:
        """Offsets in joint order [counts], shape (4,)."""
        return np.array([j.offset_counts for j in self.joints.values()])

    def counts_to_torque_n_m(self, bridge_counts: npt.ArrayLike) -> FloatArray:
        """Joint torque from raw bridge counts, ``(counts − offset)/scale`` [N·m].

        Args:
            bridge_counts: shape (4,) or (n, 4) [counts], joint order.
        """
        c = np.asarray(bridge_counts, dtype=np.float64)
        out: FloatArray = (c - self.offset_counts) / self.scale_counts_per_n_m
        return out

    def torque_n_m_to_counts(self, torque_n_m: npt.ArrayLike) -> FloatArray:
        """The inverse: ``offset + scale · τ`` (unrounded) [counts]."""
        t = np.asarray(torque_n_m, dtype=np.float64)
        out: FloatArray = self.offset_counts + self.scale_counts_per_n_m * t
        return out


@dataclass(frozen=True, slots=True)
class RegressorRecord:
    name: str
    terms: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class GravityFitSummary:
    n_samples: int
    rank: int
    condition_number: float
    forgetting_factor: float
    residual_rms_n_m: tuple[float, ...]
    n_validation_poses: int
    validation_rms_n_m: tuple[float, ...]
    validation_relative_rms: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class GravityParametersRecord:
    """The content of ``gravity_parameters.yaml``; rows of φ in the model's joint order."""

    schema_version: int
    kind: str
    robot: str
    created_utc: str
    identification_id: str
    calibration_id: str
    calibration_created_utc: str
    source: SourceRecord
    regressor: RegressorRecord
    phi_n_m: dict[str, tuple[float, ...]]
    phi_standard_error_n_m: dict[str, tuple[float, ...]]
    fit: GravityFitSummary

    @property
    def phi(self) -> FloatArray:
        """φ, shape (4, p) [N·m per unit of W]."""
        return np.array([list(row) for row in self.phi_n_m.values()], dtype=np.float64)

    def gravity_regressor(self) -> GravityRegressor:
        """The W(q) this φ belongs to."""
        return regressor_by_name(self.regressor.name)


# --------------------------------------------------------------------------- hashing, io


def _content_id(data: Mapping[str, Any], id_key: str) -> str:
    """sha256 of the canonical JSON of everything but the id itself, first 16 hex digits."""
    body = {k: v for k, v in data.items() if k != id_key}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _plain(obj: Any) -> Any:
    """Dataclasses, mappings and tuples → plain dicts, lists, floats (for YAML and the hash)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj)
    if isinstance(obj, (np.integer, int)) and not isinstance(obj, bool):
        return int(obj)
    return obj


def _write_yaml(path: Path, data: Mapping[str, Any], header: str) -> None:
    """Write atomically (temporary file, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    text = header + yaml.safe_dump(dict(data), sort_keys=False, allow_unicode=True)
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def format_utc(t: datetime) -> str:
    """ISO 8601 in UTC with a ``Z``, to the second."""
    if t.tzinfo is None:
        raise ValueError("created_utc must be timezone-aware")
    return t.astimezone(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _read_checked(
    path: Path, kind: str, robot: str, joint_names: Sequence[str], command: str
) -> dict[str, Any]:
    """Read a result file and check what must hold before its fields are converted."""
    if not path.is_file():
        raise CalibrationFileError(path, f"no {kind.replace('_', ' ')} file", command)
    try:
        data = read_yaml(path)
    except ConfigError as exc:
        raise CalibrationFileError(path, exc.reason, command) from exc
    if not isinstance(data, dict):
        raise CalibrationFileError(path, "not a mapping at the top level", command)
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        raise CalibrationFileError(
            path,
            f"schema version {version!r}, this berthil reads version {SCHEMA_VERSION}",
            command,
        )
    if data.get("kind") != kind:
        raise CalibrationFileError(path, f"kind {data.get('kind')!r}, expected {kind!r}", command)
    if data.get("robot") != robot:
        raise CalibrationFileError(
            path, f"written for robot {data.get('robot')!r}, this is {robot!r}", command
        )
    joints_key = "joints" if kind == BRIDGE_KIND else "phi_n_m"
    found = data.get(joints_key)
    names = list(found) if isinstance(found, dict) else found
    if names != list(joint_names):
        raise CalibrationFileError(
            path,
            f"{joints_key} has joints {names!r}, the model has {list(joint_names)} (same order)",
            command,
        )
    return data


def _convert_checked(cls: type[Any], data: dict[str, Any], path: Path, command: str) -> Any:
    try:
        return convert(cls, data, str(path))
    except ConfigError as exc:
        raise CalibrationFileError(path, f"{exc.key_path}: {exc.reason}", command) from exc


def _check_id(data: Mapping[str, Any], id_key: str, path: Path, command: str) -> None:
    expected = _content_id(_plain(data), id_key)
    if data.get(id_key) != expected:
        raise CalibrationFileError(
            path,
            f"{id_key} {data.get(id_key)!r} does not match the content ({expected}): the file "
            "was edited after it was written",
            command,
        )


# --------------------------------------------------------------------------- bridge file


def bridge_record_from_fit(
    fit: BridgeFit,
    *,
    robot: str,
    created_utc: datetime,
    emulator_seed: int | None,
    weights_kg: Sequence[float],
    emulator_plant_id: str | None = None,
) -> BridgeCalibrationRecord:
    """The file content for a fit (with its content hash)."""
    record = BridgeCalibrationRecord(
        schema_version=SCHEMA_VERSION,
        kind=BRIDGE_KIND,
        robot=robot,
        created_utc=format_utc(created_utc),
        calibration_id="",
        source=SourceRecord(emulator_seed=emulator_seed, emulator_plant_id=emulator_plant_id),
        joints=dict(fit.joints),
        fit=BridgeFitSummary(
            n_poses=fit.n_poses,
            n_readings=int(fit.pose_index.shape[0]),
            weights_kg=tuple(float(w) for w in weights_kg),
            warnings=tuple(w.message for w in fit.warnings),
        ),
    )
    cid = _content_id(_plain(record), "calibration_id")
    return dataclasses.replace(record, calibration_id=cid)


def write_bridge_calibration(path: Path, record: BridgeCalibrationRecord) -> None:
    """Write ``bridge_calibration.yaml`` (atomically)."""
    _write_yaml(
        path,
        _plain(record),
        "# Bridge calibration of the joint torque sensors, written by `berthil calibrate`.\n"
        "# counts = offset_counts + scale_counts_per_n_m * torque_n_m. Do not edit: the\n"
        "# calibration_id is a hash of the content and the gravity parameters refer to it.\n",
    )


def load_bridge_calibration(
    path: Path, *, robot: str, joint_names: Sequence[str]
) -> BridgeCalibrationRecord:
    """Load and check ``bridge_calibration.yaml`` (refusals in the module docstring).

    Raises:
        CalibrationFileError: naming the file and ``berthil calibrate``.
    """
    data = _read_checked(path, BRIDGE_KIND, robot, joint_names, CALIBRATE_COMMAND)
    record: BridgeCalibrationRecord = _convert_checked(
        BridgeCalibrationRecord, data, path, CALIBRATE_COMMAND
    )
    _check_id(data, "calibration_id", path, CALIBRATE_COMMAND)
    if np.any(record.scale_counts_per_n_m <= 0.0):
        raise CalibrationFileError(path, "a scale is not positive", CALIBRATE_COMMAND)
    return record


# --------------------------------------------------------------------------- gravity file


def gravity_record(
    *,
    phi: npt.ArrayLike,
    phi_standard_error: npt.ArrayLike,
    regressor: GravityRegressor,
    calibration: BridgeCalibrationRecord,
    created_utc: datetime,
    emulator_seed: int | None,
    fit: GravityFitSummary,
    emulator_plant_id: str | None = None,
) -> GravityParametersRecord:
    """The file content for an identified φ (with its content hash)."""
    phi_a = np.asarray(phi, dtype=np.float64)
    se_a = np.asarray(phi_standard_error, dtype=np.float64)
    names = calibration.joint_names
    shape = (len(names), regressor.n_terms)
    if phi_a.shape != shape or se_a.shape != shape:
        raise BerthilError(f"φ and its errors must have shape {shape}, got {phi_a.shape}")
    record = GravityParametersRecord(
        schema_version=SCHEMA_VERSION,
        kind=GRAVITY_KIND,
        robot=calibration.robot,
        created_utc=format_utc(created_utc),
        identification_id="",
        calibration_id=calibration.calibration_id,
        calibration_created_utc=calibration.created_utc,
        source=SourceRecord(emulator_seed=emulator_seed, emulator_plant_id=emulator_plant_id),
        regressor=RegressorRecord(name=regressor.name, terms=regressor.term_names),
        phi_n_m={n: tuple(row) for n, row in zip(names, phi_a.tolist(), strict=True)},
        phi_standard_error_n_m={n: tuple(row) for n, row in zip(names, se_a.tolist(), strict=True)},
        fit=fit,
    )
    gid = _content_id(_plain(record), "identification_id")
    return dataclasses.replace(record, identification_id=gid)


def write_gravity_parameters(path: Path, record: GravityParametersRecord) -> None:
    """Write ``gravity_parameters.yaml`` (atomically)."""
    _write_yaml(
        path,
        _plain(record),
        "# Gravity torque parameters, T_G = phi W(q) (eq. (19)), written by `berthil identify`\n"
        "# from torques measured with the bridge calibration calibration_id. Do not edit.\n",
    )


def load_gravity_parameters(
    path: Path, *, calibration: BridgeCalibrationRecord
) -> GravityParametersRecord:
    """Load and check ``gravity_parameters.yaml`` against the current calibration.

    Raises:
        CalibrationFileError: naming the file and ``berthil identify``.
    """
    data = _read_checked(
        path, GRAVITY_KIND, calibration.robot, calibration.joint_names, IDENTIFY_COMMAND
    )
    record: GravityParametersRecord = _convert_checked(
        GravityParametersRecord, data, path, IDENTIFY_COMMAND
    )
    _check_id(data, "identification_id", path, IDENTIFY_COMMAND)
    if record.calibration_id != calibration.calibration_id:
        raise CalibrationFileError(
            path,
            f"φ was identified with bridge calibration {record.calibration_id} (created "
            f"{record.calibration_created_utc}); the current calibration is "
            f"{calibration.calibration_id} (created {calibration.created_utc})",
            IDENTIFY_COMMAND,
        )
    try:
        regressor = record.gravity_regressor()
    except BerthilError as exc:
        raise CalibrationFileError(path, str(exc), IDENTIFY_COMMAND) from exc
    if record.regressor.terms != regressor.term_names:
        raise CalibrationFileError(
            path,
            f"regressor {regressor.name!r} has terms {list(regressor.term_names)} in this "
            f"berthil, the file has {list(record.regressor.terms)}",
            IDENTIFY_COMMAND,
        )
    for name, row in record.phi_n_m.items():
        se = record.phi_standard_error_n_m.get(name, ())
        if len(row) != regressor.n_terms or len(se) != regressor.n_terms:
            raise CalibrationFileError(
                path,
                f"phi_n_m.{name} and its standard errors need {regressor.n_terms} numbers,"
                f" got {len(row)} and {len(se)}",
                IDENTIFY_COMMAND,
            )
    return record


# --------------------------------------------------------------------------- for the controller


@dataclass(frozen=True, slots=True)
class LoadedCalibration:
    """Both result files, checked against each other, and the estimator they make.

    Attributes:
        bridge: the bridge calibration (counts → N·m: ``bridge.counts_to_torque_n_m``).
        gravity: φ and its regressor (``T_G = φ·W(q)``).
        estimator: T_meas, T_G, T_ext and F_ext per cycle.
    """

    bridge: BridgeCalibrationRecord
    gravity: GravityParametersRecord
    estimator: ExternalForceEstimator


def make_estimator(
    bridge: BridgeCalibrationRecord,
    gravity: GravityParametersRecord,
    config: ExternalForceConfig,
) -> ExternalForceEstimator:
    """The per-cycle estimator from the two records and ``calibration.external_force``."""
    return ExternalForceEstimator(
        scale_counts_per_n_m=bridge.scale_counts_per_n_m.tolist(),
        offset_counts=bridge.offset_counts.tolist(),
        phi=gravity.phi,
        regressor=gravity.gravity_regressor(),
        dead_zone_n_m=config.dead_zone_n_m,
        method=ForceInverse(config.inverse),
        min_singular_value_m_per_rad=config.min_singular_value_m_per_rad,
        damping_m_per_rad=config.damping_m_per_rad,
    )


def load_calibration(
    config: CalibrationConfig,
    *,
    robot: str,
    joint_names: Sequence[str],
    emulated_plant: str | None = None,
) -> LoadedCalibration:
    """Load ``bridge_calibration.yaml`` and ``gravity_parameters.yaml`` from
    ``calibration.results_dir`` and check them (what the controller calls at start).

    Args:
        config: the ``calibration`` config section.
        robot: the model's robot name (``ArmModel.robot_name``).
        joint_names: the model's joint names, in order.
        emulated_plant: the :func:`emulated_plant_id` of the emulated arm the results are
            for (None: the real robot, or no check).

    Raises:
        CalibrationFileError: a file is missing or refused; the message names the
            command to run (``berthil calibrate`` or ``berthil identify``).
    """
    paths = ResultPaths.from_config(config)
    bridge = load_bridge_calibration(paths.bridge_calibration, robot=robot, joint_names=joint_names)
    if emulated_plant is not None:
        check_emulated_source(
            bridge.source, emulated_plant, paths.bridge_calibration, CALIBRATE_COMMAND
        )
    gravity = load_gravity_parameters(paths.gravity_parameters, calibration=bridge)
    if emulated_plant is not None:
        check_emulated_source(
            gravity.source, emulated_plant, paths.gravity_parameters, IDENTIFY_COMMAND
        )
    estimator = make_estimator(bridge, gravity, config.external_force)
    return LoadedCalibration(bridge, gravity, estimator)
