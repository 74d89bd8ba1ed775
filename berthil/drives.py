"""The drives' parameters (``drivers/drive_params.yaml``) and the unit conversions they define.

Pure: numbers in, numbers out. Both sides of the bus use these conversions:
the emulator to turn a commanded current into joint torque and a torque into
bridge counts, the controller to turn torque into current and counts into
radians. The *nominal* bridge scale computed here is only a starting point:
the true scale and offset of each bridge are found by calibration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from berthil.config.loader import load_file
from berthil.config.schema import MakeError
from berthil.config.typed import bounds
from berthil.errors import ConfigError
from berthil.paths import DRIVERS_DIR

DRIVE_PARAMS_PATH: Path = DRIVERS_DIR / "drive_params.yaml"
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BridgeParams:
    """Strain-gauge Wheatstone bridge, amplifier and ADC of one joint's torque sensor."""

    excitation_v: float = field(metadata=bounds(gt=0.0, le=24.0))
    sensitivity_mv_per_v: float = field(metadata=bounds(gt=0.0, le=100.0))
    rated_torque_n_m: float = field(metadata=bounds(gt=0.0))
    amplifier_gain: float = field(metadata=bounds(gt=0.0))
    adc_bits: int = field(metadata=bounds(ge=8, le=16))
    adc_full_scale_v: float = field(metadata=bounds(gt=0.0))

    @property
    def adc_max_count(self) -> int:
        """Largest positive reading of the signed ADC [counts]."""
        return int(2 ** (self.adc_bits - 1) - 1)

    @property
    def nominal_counts_per_n_m(self) -> float:
        """Bridge reading per joint torque from the data-sheet numbers [counts/(N·m)]."""
        volts_per_n_m = (
            self.sensitivity_mv_per_v * 1e-3 * self.excitation_v / self.rated_torque_n_m
        ) * self.amplifier_gain
        volts_per_count = self.adc_full_scale_v / 2 ** (self.adc_bits - 1)
        return float(volts_per_n_m / volts_per_count)

    @property
    def measurable_torque_n_m(self) -> float:
        """Torque at which the ADC saturates, with the nominal scale and zero offset [N·m]."""
        return self.adc_max_count / self.nominal_counts_per_n_m


@dataclass(frozen=True, slots=True)
class JointDriveParams:
    """One joint's drive: motor, gear, current limit, encoder, torque sensor."""

    node_id: int = field(metadata=bounds(ge=1, le=127))
    torque_constant_n_m_per_a: float = field(metadata=bounds(gt=0.0))
    gear_ratio: float = field(metadata=bounds(gt=0.0))
    current_limit_ma: int = field(metadata=bounds(gt=0, le=32767))
    encoder_counts_per_rev: int = field(metadata=bounds(ge=16, le=131072))
    bridge: BridgeParams

    @property
    def joint_torque_per_current_n_m_per_a(self) -> float:
        """Joint torque per motor current, torque constant × gear ratio [N·m/A]."""
        return self.torque_constant_n_m_per_a * self.gear_ratio

    @property
    def max_torque_n_m(self) -> float:
        """Joint torque at the current limit [N·m]."""
        return self.current_limit_ma * 1e-3 * self.joint_torque_per_current_n_m_per_a

    @property
    def rad_per_count(self) -> float:
        """Encoder resolution at the joint [rad/count]."""
        return 2.0 * math.pi / self.encoder_counts_per_rev


@dataclass(frozen=True, slots=True)
class DriveParamsFile:
    """The schema of ``drivers/drive_params.yaml``."""

    joints: dict[str, JointDriveParams]

    def validate(self, make_error: MakeError) -> None:
        ids = [j.node_id for j in self.joints.values()]
        if len(set(ids)) != len(ids):
            raise make_error("joints", f"node ids must be unique, got {ids}")


class DriveSet:
    """The drives of the arm in the model's joint order, with vectorised conversions.

    All arrays have shape (n,) in joint order.
    """

    def __init__(self, joints: dict[str, JointDriveParams]) -> None:
        self.joint_names: tuple[str, ...] = tuple(joints)
        self.joints: tuple[JointDriveParams, ...] = tuple(joints.values())
        self.node_ids: tuple[int, ...] = tuple(j.node_id for j in self.joints)
        self.torque_per_current_n_m_per_ma: FloatArray = np.array(
            [j.joint_torque_per_current_n_m_per_a * 1e-3 for j in self.joints]
        )
        self.current_limit_ma: FloatArray = np.array(
            [float(j.current_limit_ma) for j in self.joints]
        )
        self.rad_per_count: FloatArray = np.array([j.rad_per_count for j in self.joints])
        self.bridge_nominal_counts_per_n_m: FloatArray = np.array(
            [j.bridge.nominal_counts_per_n_m for j in self.joints]
        )

    @classmethod
    def load(cls, path: Path = DRIVE_PARAMS_PATH) -> DriveSet:
        """Load the drive parameters file (strict, see :mod:`berthil.config`)."""
        return cls(load_file(DriveParamsFile, path).joints)

    def check_joint_names(self, model_joint_names: Sequence[str], source: str) -> None:
        """Refuse parameters whose joints are not the model's joints in the model's order."""
        if tuple(model_joint_names) != self.joint_names:
            raise ConfigError(
                source,
                "joints",
                f"joints {list(self.joint_names)} do not match the model's joints"
                f" {list(model_joint_names)} (same names, same order)",
            )

    def current_ma_to_torque_n_m(self, current_ma: FloatArray) -> FloatArray:
        """Joint torque produced by motor currents (no limit applied) [N·m]."""
        return current_ma * self.torque_per_current_n_m_per_ma

    def torque_n_m_to_current_ma(self, torque_n_m: FloatArray) -> FloatArray:
        """Motor current that produces the joint torques (no limit applied) [mA]."""
        return torque_n_m / self.torque_per_current_n_m_per_ma

    def counts_to_rad(self, counts: FloatArray) -> FloatArray:
        """Joint angles from encoder counts [rad]."""
        return counts * self.rad_per_count

    def rad_to_counts(self, angle_rad: FloatArray) -> npt.NDArray[np.int64]:
        """Encoder counts for joint angles, rounded to the nearest count."""
        return np.rint(angle_rad / self.rad_per_count).astype(np.int64)
