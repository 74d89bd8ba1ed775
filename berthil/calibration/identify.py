"""The φ identification procedure (``berthil identify``): eq. (19) on an excitation
trajectory, validated at held-out poses.

1. **Poses.** ``identification.waypoints`` random poses and ``validation_poses`` more,
   drawn from ``identification.seed``, uniformly ``calibration.poses.margin_deg``
   inside the joint limits, keeping the model's gravity torque within
   ``poses.torque_limit_fraction`` of each joint's torque limit. The waypoints are
   visited as a nearest-neighbour tour from where the arm is.
2. **Excitation.** The arm moves slowly through the waypoints (minimum-jerk moves at
   ``identification.max_speed_deg_per_s`` under the hold law) and comes to rest at each
   (:meth:`~berthil.calibration.procedure.HeldArm.settle`); there,
   ``samples_per_waypoint`` cycles of ok feedback are the samples: the measured torque
   ``T_meas = (counts − offset)/scale`` (the bridge calibration) and ``W(q)``. The
   recursive least squares (:class:`~berthil.calibration.rls.RecursiveLeastSquares`,
   forgetting factor ``rls_forgetting_factor``) takes each at once and reports its
   convergence (a-priori residual, parameter change) through ``progress``.
   Only the arm at rest is sampled: while it moves the gauges also read the inertial
   torque ``M_link q̈ + V q̇``, which the model predicts only as well as it knows the
   inertias and the payload (with the emulator's ``model_error.yaml`` — links 20 %
   heavier, 0.5 kg more at the hand — samples taken along moves at 30°/s, even with the
   model's inertial torque taken off, left φ 1–2.5 % of the largest gravity torque off;
   at rest it is a tenth of that).
3. **Checks.** Rank and condition number of the stacked regressor: not full rank is a
   :class:`~berthil.calibration.errors.RankDeficientError`, a condition number above
   ``max_condition_number`` an :class:`~berthil.calibration.errors.IllConditionedError`
   — no φ. The batch least squares on the same samples is the reference (standard
   errors of φ; the RLS estimate must agree with it).
4. **Validation.** The arm is held at each validation pose (never part of the fit) and
   a reading is averaged there; ``φ·W(q)`` is compared with the measured torque: RMS
   per joint [N·m] and relative to that joint's largest gravity torque over the limits.

Pure: runs on the :class:`~berthil.calibration.procedure.HeldArm` it is given.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import CalibrationError, IllConditionedError, RankDeficientError
from berthil.calibration.poses import nearest_neighbour_tour
from berthil.calibration.procedure import ArmStats, HeldArm, Progress, ProgressFn
from berthil.calibration.regressor import GravityRegressor, regressor_by_name
from berthil.calibration.results import (
    BridgeCalibrationRecord,
    GravityFitSummary,
    GravityParametersRecord,
    gravity_record,
)
from berthil.calibration.rls import (
    BatchFit,
    Conditioning,
    RecursiveLeastSquares,
    batch_least_squares,
    regressor_conditioning,
)
from berthil.config.calibration_schema import CalibrationConfig
from berthil.drives import DriveSet
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class IdentificationSettings:
    """What the identification does (``calibration.identification`` and ``poses``).

    Attributes:
        regressor: W(q).
        forgetting_factor: λ of the RLS.
        initial_covariance: P₀ = this × I.
        seed: draws the waypoints and the validation poses.
        n_waypoints: poses of the excitation trajectory.
        max_speed_rad_per_s: peak joint speed of its moves [rad/s].
        samples_per_waypoint: cycles sampled at rest at each waypoint.
        n_validation_poses: held-out poses.
        max_condition_number: the largest accepted condition number of the stack.
        margin_rad: poses at least this far inside the limits [rad].
        torque_limit_n_m: per joint, |G(q)| of a pose stays below this [N·m], (4,).
    """

    regressor: GravityRegressor
    forgetting_factor: float
    initial_covariance: float
    seed: int
    n_waypoints: int
    max_speed_rad_per_s: float
    samples_per_waypoint: int
    n_validation_poses: int
    max_condition_number: float
    margin_rad: float
    torque_limit_n_m: tuple[float, ...]

    @classmethod
    def from_config(cls, config: CalibrationConfig, drives: DriveSet) -> IdentificationSettings:
        ident = config.identification
        frac = config.poses.torque_limit_fraction
        return cls(
            regressor=regressor_by_name(ident.regressor),
            forgetting_factor=ident.rls_forgetting_factor,
            initial_covariance=ident.rls_initial_covariance,
            seed=ident.seed,
            n_waypoints=ident.waypoints,
            max_speed_rad_per_s=math.radians(ident.max_speed_deg_per_s),
            samples_per_waypoint=ident.samples_per_waypoint,
            n_validation_poses=ident.validation_poses,
            max_condition_number=ident.max_condition_number,
            margin_rad=math.radians(config.poses.margin_deg),
            torque_limit_n_m=tuple(
                frac * min(j.max_torque_n_m, j.bridge.measurable_torque_n_m) for j in drives.joints
            ),
        )


def random_feasible_poses(
    model: ArmModel,
    n: int,
    rng: np.random.Generator,
    *,
    margin_rad: float,
    torque_limit_n_m: npt.ArrayLike,
) -> FloatArray:
    """``n`` poses [rad], shape (n, 4): uniform ``margin_rad`` inside the limits, with
    ``|G(q)|`` below ``torque_limit_n_m`` per joint (others are drawn again)."""
    lo = model.lower_limits_rad + margin_rad
    hi = model.upper_limits_rad - margin_rad
    limit = np.asarray(torque_limit_n_m, dtype=np.float64)
    out: list[FloatArray] = []
    for _ in range(1000 * max(n, 1)):
        if len(out) == n:
            break
        q = rng.uniform(lo, hi)
        if np.all(np.abs(model.gravity(q)) <= limit):
            out.append(q)
    else:
        raise CalibrationError(
            f"found only {len(out)} of {n} poses whose gravity torque stays within the limits"
        )
    return np.array(out, dtype=np.float64).reshape(n, model.nq)


def largest_gravity_torque_n_m(model: ArmModel, levels: int = 9) -> FloatArray:
    """Per joint, the largest |G_i(q)| over a grid of ``levels`` values per joint spanning
    the joint limits [N·m], shape (4,): the scale of the validation's relative RMS."""
    axes = [
        np.linspace(lo, hi, levels)
        for lo, hi in zip(model.lower_limits_rad, model.upper_limits_rad, strict=True)
    ]
    grid = np.array(list(itertools.product(*axes)))
    g = np.stack([model.gravity(q) for q in grid])
    return np.asarray(np.max(np.abs(g), axis=0), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Validation:
    """φ·W(q) against the torques measured at the held-out poses.

    Attributes:
        poses_rad: the held-out poses as measured (mean q) [rad], shape (k, 4).
        measured_torque_n_m: T_meas there [N·m], (k, 4).
        predicted_torque_n_m: φ·W(q) there [N·m], (k, 4).
        rms_n_m: per joint RMS of the difference [N·m], (4,).
        largest_gravity_torque_n_m: per joint, the largest |G| over the limits [N·m], (4,).
    """

    poses_rad: FloatArray
    measured_torque_n_m: FloatArray
    predicted_torque_n_m: FloatArray
    rms_n_m: FloatArray
    largest_gravity_torque_n_m: FloatArray

    @property
    def relative_rms(self) -> FloatArray:
        """RMS / largest gravity torque, per joint, (4,)."""
        out: FloatArray = self.rms_n_m / self.largest_gravity_torque_n_m
        return out


@dataclass(frozen=True, slots=True)
class IdentificationRun:
    """What :func:`identify_gravity` did and found.

    Attributes:
        regressor: W(q).
        phi: φ from the RLS, shape (4, p) [N·m per unit of W].
        batch: the batch least-squares reference (standard errors, residuals, conditioning).
        conditioning: rank and condition number of the stacked regressor.
        rls_parameter_change: per sample, ‖Δφ‖ of the RLS update, shape (N,).
        rls_residual_n_m: per sample, the a-priori residual, shape (N, 4) [N·m].
        samples_q_rad: the fit's poses [rad], shape (N, 4).
        samples_torque_n_m: T_meas at them [N·m], shape (N, 4).
        waypoints_rad: the excitation waypoints, visiting order [rad], (n, 4).
        validation: the held-out check.
        stats: cycles, saturations, degraded cycles, retries.
        duration_s: time the procedure took, in control cycles [s].
        forgetting_factor: λ of the RLS.
    """

    regressor: GravityRegressor
    phi: FloatArray
    batch: BatchFit
    conditioning: Conditioning
    rls_parameter_change: FloatArray
    rls_residual_n_m: FloatArray
    samples_q_rad: FloatArray
    samples_torque_n_m: FloatArray
    waypoints_rad: FloatArray
    validation: Validation
    stats: ArmStats
    duration_s: float
    forgetting_factor: float

    @property
    def fit_predicted_torque_n_m(self) -> FloatArray:
        """φ·W(q) at the fit's samples [N·m], shape (N, 4)."""
        out: FloatArray = self.regressor.evaluate_many(self.samples_q_rad) @ self.phi.T
        return out

    @property
    def rls_batch_difference(self) -> float:
        """max |φ_RLS − φ_batch| [N·m]: the RLS's convergence to the batch solution."""
        return float(np.max(np.abs(self.phi - self.batch.parameters)))

    def summary(self) -> GravityFitSummary:
        """The ``fit`` block of ``gravity_parameters.yaml``."""
        val = self.validation
        return GravityFitSummary(
            n_samples=int(self.samples_q_rad.shape[0]),
            rank=self.conditioning.rank,
            condition_number=self.conditioning.condition_number,
            forgetting_factor=self.forgetting_factor,
            residual_rms_n_m=tuple(float(x) for x in self.batch.residual_rms_n_m),
            n_validation_poses=int(val.poses_rad.shape[0]),
            validation_rms_n_m=tuple(float(x) for x in val.rms_n_m),
            validation_relative_rms=tuple(float(x) for x in val.relative_rms),
        )

    def record(
        self,
        *,
        calibration: BridgeCalibrationRecord,
        created_utc: datetime,
        emulator_seed: int | None,
        emulator_plant_id: str | None = None,
    ) -> GravityParametersRecord:
        """The content of ``gravity_parameters.yaml``: φ (RLS), its standard errors (batch
        reference), the regressor, the calibration it was measured with, the summary."""
        return gravity_record(
            phi=self.phi,
            phi_standard_error=self.batch.standard_errors,
            regressor=self.regressor,
            calibration=calibration,
            created_utc=created_utc,
            emulator_seed=emulator_seed,
            fit=self.summary(),
            emulator_plant_id=emulator_plant_id,
        )


def identify_gravity(
    arm: HeldArm,
    bridge: BridgeCalibrationRecord,
    config: CalibrationConfig,
    *,
    progress: ProgressFn | None = None,
) -> IdentificationRun:
    """Identify φ of eq. (19) on ``arm`` (module docstring).

    Args:
        arm: the held arm.
        bridge: the bridge calibration the torques are measured with.
        config: the ``calibration`` section.
        progress: called after each waypoint (task ``excite``, detail: the last
            ``parameter_change`` and the a-priori ``residual_rms_n_m`` of its samples)
            and per validation pose (task ``validate``).

    Raises:
        RankDeficientError, IllConditionedError: the excitation does not determine φ.
        ProcedureError (and subclasses): the arm could not be run as asked.
    """
    model = arm.model
    settings = IdentificationSettings.from_config(config, arm.session.drives)
    reg = settings.regressor
    rng = np.random.default_rng(settings.seed)
    margin, limit = settings.margin_rad, settings.torque_limit_n_m
    waypoints = random_feasible_poses(
        model, settings.n_waypoints, rng, margin_rad=margin, torque_limit_n_m=limit
    )
    held_out = random_feasible_poses(
        model, settings.n_validation_poses, rng, margin_rad=margin, torque_limit_n_m=limit
    )
    waypoints = waypoints[nearest_neighbour_tour(waypoints, arm.target_rad)]
    for q in (*waypoints, *held_out):
        arm.check_target(q)
    t0 = arm.time_s
    rls = RecursiveLeastSquares(
        reg.n_terms,
        model.nq,
        forgetting_factor=settings.forgetting_factor,
        initial_covariance=settings.initial_covariance,
    )
    w_rows: list[list[float]] = []
    y_rows: list[FloatArray] = []
    q_rows: list[FloatArray] = []
    changes: list[float] = []
    residuals: list[FloatArray] = []
    per_waypoint = settings.samples_per_waypoint
    planned = per_waypoint * len(waypoints)

    for k, wp in enumerate(waypoints):
        arm.move_to(wp, max_speed_rad_per_s=settings.max_speed_rad_per_s)
        qs, counts = arm.measure(per_waypoint)
        torques = bridge.counts_to_torque_n_m(counts)
        for q, y in zip(qs, torques, strict=True):
            w = reg.evaluate_list(q.tolist())
            step = rls.update(w, y)
            w_rows.append(w)
            y_rows.append(y)
            q_rows.append(q)
            changes.append(step.parameter_change)
            residuals.append(step.residual_n_m)
        if progress is not None:
            recent = np.array(residuals[-per_waypoint:])
            progress(
                Progress(
                    "excite",
                    len(w_rows),
                    planned,
                    f"waypoint {k + 1}/{len(waypoints)}",
                    {
                        "parameter_change": changes[-1],
                        "residual_rms_n_m": float(np.sqrt(np.mean(recent * recent))),
                    },
                )
            )
    w_stack = np.array(w_rows, dtype=np.float64).reshape(-1, reg.n_terms)
    y_stack = np.array(y_rows, dtype=np.float64).reshape(-1, model.nq)
    if w_stack.shape[0] < reg.n_terms:
        raise RankDeficientError(
            f"{w_stack.shape[0]} samples for {reg.n_terms} terms of W: the excitation is too short",
            rank=w_stack.shape[0],
            n_terms=reg.n_terms,
        )
    cond = regressor_conditioning(w_stack)
    if cond.full_rank and cond.condition_number > settings.max_condition_number:
        raise IllConditionedError(
            f"the stacked regressor ({w_stack.shape[0]} samples, {reg.n_terms} terms of"
            f" {reg.name!r}) has condition number {cond.condition_number:.3g} > "
            f"{settings.max_condition_number:g}: the trajectory does not excite W enough "
            "(more waypoints, another seed, or a smaller W)",
            condition_number=cond.condition_number,
        )
    batch = batch_least_squares(w_stack, y_stack)  # raises RankDeficientError
    phi = rls.parameters

    vq: list[FloatArray] = []
    vt: list[FloatArray] = []
    for k, q in enumerate(held_out):
        arm.move_to(q)
        qs, counts = arm.measure()
        vq.append(qs.mean(axis=0))
        vt.append(bridge.counts_to_torque_n_m(counts.mean(axis=0)))
        if progress is not None:
            progress(
                Progress("validate", k + 1, len(held_out), f"held-out pose {k + 1}/{len(held_out)}")
            )
    vq_a = np.array(vq)
    vt_a = np.array(vt)
    pred = reg.evaluate_many(vq_a) @ phi.T
    validation = Validation(
        poses_rad=vq_a,
        measured_torque_n_m=vt_a,
        predicted_torque_n_m=pred,
        rms_n_m=np.sqrt(np.mean((pred - vt_a) ** 2, axis=0)),
        largest_gravity_torque_n_m=largest_gravity_torque_n_m(model),
    )
    return IdentificationRun(
        regressor=reg,
        phi=phi,
        batch=batch,
        conditioning=cond,
        rls_parameter_change=np.array(changes),
        rls_residual_n_m=np.array(residuals).reshape(-1, model.nq),
        samples_q_rad=np.array(q_rows).reshape(-1, model.nq),
        samples_torque_n_m=y_stack,
        waypoints_rad=waypoints,
        validation=validation,
        stats=arm.stats,
        duration_s=arm.time_s - t0,
        forgetting_factor=settings.forgetting_factor,
    )
