"""Config schema of the calibration, the φ identification and the external-force estimate
(``calibration:`` in config/default.yaml; code in :mod:`berthil.calibration`).

Per-joint tuples are in the model's joint order (shoulder flexion, shoulder abduction,
humeral rotation, elbow flexion). There are no defaults here: every value lives, with a
comment, in config/default.yaml.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from berthil.config.typed import bounds
from berthil.errors import ConfigError

Vec4 = tuple[float, float, float, float]
MakeErrorFn = Callable[[str, str], ConfigError]


@dataclass(frozen=True, slots=True)
class CalibrationPosesConfig:
    """How the held poses of ``berthil calibrate`` are chosen (berthil.calibration.poses)."""

    count: int = field(metadata=bounds(ge=3, le=64, doc="number of held poses"))
    margin_deg: float = field(
        metadata=bounds(ge=3.0, le=20.0, doc="every joint at least this far inside its limits")
    )
    grid_levels: int = field(metadata=bounds(ge=2, le=9, doc="candidate values per joint"))
    torque_limit_fraction: float = field(
        metadata=bounds(gt=0.0, le=1.0, doc="|torque| <= this x min(drive limit, bridge range)")
    )
    min_separation_deg: float = field(
        metadata=bounds(ge=0.0, le=90.0, doc="poses differ by more than this in some joint")
    )


@dataclass(frozen=True, slots=True)
class BridgeFitConfig:
    """Checks of the bridge fit (berthil.calibration.bridge)."""

    excitation_warn_n_m: Vec4 = field(
        metadata=bounds(ge=0.0, le=100.0, doc="warn when the weights change a torque by less")
    )
    never_loaded_n_m: float = field(
        metadata=bounds(gt=0.0, le=10.0, doc="error when the weights change a torque by less")
    )
    stuck_bridge_counts: float = field(
        metadata=bounds(ge=0.0, le=1000.0, doc="readings spanning at most this are stuck")
    )
    min_distinct_poses: int = field(metadata=bounds(ge=1, le=64, doc="fewest distinct poses"))
    distinct_pose_deg: float = field(
        metadata=bounds(gt=0.0, le=90.0, doc="poses closer than this in every joint are one")
    )


@dataclass(frozen=True, slots=True)
class ProcedureConfig:
    """How ``berthil calibrate`` and ``identify`` run the arm (berthil.calibration.procedure)."""

    max_speed_deg_per_s: float = field(
        metadata=bounds(gt=0.0, le=180.0, doc="peak joint speed of the minimum-jerk moves")
    )
    settle_speed_deg_per_s: float = field(
        metadata=bounds(gt=0.0, le=30.0, doc="at rest: angle range / window time below this")
    )
    settle_cycles: int = field(
        metadata=bounds(ge=2, le=10000, doc="the window of ok cycles judged at rest")
    )
    settle_timeout_s: float = field(
        metadata=bounds(gt=0.0, le=60.0, doc="error when the arm has not settled by then")
    )
    average_cycles: int = field(metadata=bounds(ge=2, le=100000, doc="cycles per held reading"))
    max_retries: int = field(
        metadata=bounds(ge=0, le=100, doc="repeats of a reading whose feedback was not ok")
    )
    max_tracking_error_deg: float = field(
        metadata=bounds(gt=0.0, le=90.0, doc="stop when a joint is further from its target")
    )
    stop_hold_s: float = field(
        metadata=bounds(ge=0.0, le=10.0, doc="on the way out: hold this long, then disable")
    )
    operator_wait_s: float = field(
        metadata=bounds(ge=0.0, le=600.0, doc="non-interactive: the operator's time per weight")
    )


@dataclass(frozen=True, slots=True)
class IdentificationConfig:
    """φ of eq. (19) by recursive least squares (berthil.calibration.rls) on an excitation
    trajectory (berthil.calibration.identification)."""

    regressor: Literal["axial", "monomial", "general"]
    rls_forgetting_factor: float = field(metadata=bounds(gt=0.0, le=1.0, doc="λ; 1 = none"))
    rls_initial_covariance: float = field(metadata=bounds(gt=0.0, le=1e12, doc="P0 = this x I"))
    seed: int = field(metadata=bounds(ge=0, doc="draws the waypoints and validation poses"))
    waypoints: int = field(metadata=bounds(ge=2, le=1000, doc="poses the trajectory stops at"))
    max_speed_deg_per_s: float = field(
        metadata=bounds(gt=0.0, le=180.0, doc="peak joint speed along the trajectory")
    )
    samples_per_waypoint: int = field(
        metadata=bounds(ge=1, le=100000, doc="RLS samples (cycles) at rest at each waypoint")
    )
    validation_poses: int = field(
        metadata=bounds(ge=1, le=1000, doc="held-out poses, visited after the fit's data")
    )
    max_condition_number: float = field(
        metadata=bounds(gt=1.0, le=1e12, doc="refuse a worse conditioned stacked regressor")
    )


@dataclass(frozen=True, slots=True)
class ExternalForceConfig:
    """T_ext and F_ext from the torque sensors (berthil.calibration.external)."""

    dead_zone_n_m: Vec4 = field(metadata=bounds(ge=0.0, le=10.0, doc="per-joint half width"))
    inverse: Literal["svd", "pinv", "damped"]
    min_singular_value_m_per_rad: float = field(
        metadata=bounds(ge=0.0, le=1.0, doc="svd: singular values of J below this are dropped")
    )
    damping_m_per_rad: float = field(
        metadata=bounds(ge=0.0, le=1.0, doc="damped: rho of J^T (J J^T + rho^2 I)^-1")
    )


@dataclass(frozen=True, slots=True)
class HoldConfig:
    """Joint-space hold of the calibration procedures (berthil.control.hold)."""

    stiffness_n_m_per_rad: Vec4 = field(metadata=bounds(ge=0.0, le=1000.0))
    damping_n_m_s_per_rad: Vec4 = field(metadata=bounds(ge=0.0, le=100.0))


@dataclass(frozen=True, slots=True)
class CalibrationConfig:
    """Bridge calibration, φ identification, external force, and where results go."""

    results_dir: str
    """Result files of ``berthil calibrate`` / ``identify``; relative to the repository root."""
    weights_kg: tuple[float, ...] = field(
        metadata=bounds(gt=0.0, le=10.0, doc="weights hung at the hand in each pose")
    )
    poses: CalibrationPosesConfig
    fit: BridgeFitConfig
    identification: IdentificationConfig
    external_force: ExternalForceConfig
    hold: HoldConfig
    procedure: ProcedureConfig

    def validate(self, make_error: MakeErrorFn) -> None:
        if not self.results_dir:
            raise make_error("results_dir", "must name a directory")
        if not self.weights_kg:
            raise make_error("weights_kg", "at least one weight is needed")
