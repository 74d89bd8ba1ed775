"""Bridge calibration: per joint the scale [counts/(N·m)] and offset [counts] of the
strain-gauge bridge, from held poses with and without known weights at the hand.

The bridge of joint i reads ``c = o_i + s_i · τ_i + noise`` with the torque through the
gauge at rest ``τ = G(q) − Jᵀ(q)·F_on_hand`` (paper, section IV.A; the gauge sits
between gear and link, so drive friction is not in it). A weight ``m`` hung at the hand
is ``F_on_hand = m·g⃗`` (g⃗ = (0, 0, −9.81) m/s²), so it adds ``−m·Jᵀ g⃗ = m·g·Jᵀ e_z``.

The fit, per joint:

1. **Scale from differences.** At each pose, each loaded reading minus the unloaded one:
   ``Δc = s · Δτ`` with ``Δτ = −m Jᵀ(q_m) g⃗ + (G(q_m) − G(q_0))``. The first part needs
   only the kinematics and the known weight — no mass parameter of the arm; the second
   is the model's gravity change over the small sag ``q_m − q_0`` under the load (zero
   when the hold law feeds the load forward and holds the pose). ``s`` is the least-
   squares slope through the origin; its standard error comes from the residuals.
2. **Offset from the model.** ``o = mean(c − s · τ_model)`` over every reading. This is
   the one place the model's masses enter. With a model error ``δG = G_true − G_model``
   the offset comes out as ``o + s · mean_k δG(q_k)`` (the mean over the calibration
   readings), and the measured torques ``(c − o)/s`` are then ``τ_true − mean δG``: off by
   a constant per joint. The φ identification of eq. (19) has a constant term in W
   (:mod:`berthil.calibration.regressor`), which absorbs exactly that constant, so
   ``T_ext = T_meas − φ·W(q)`` is unaffected. The pose-dependent part of ``δG`` shows up
   as the scatter of the offset residuals (``offset_residual_rms_counts``).

Before fitting, the data are checked; a typed error naming the joint is raised instead
of a fit for: a reading on the ADC rail (:class:`BridgeSaturatedError`), too few
distinct poses (:class:`AllPosesAlikeError`), a pose without its unloaded reading, a
joint whose counts do not move although its torque does (:class:`StuckBridgeError`), a
joint the weights never loaded (:class:`JointNeverLoadedError`). A joint the weights
loaded only a little gets a :class:`PoorExcitationWarning` in the result.

Pure: numpy and the arm model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import (
    AllPosesAlikeError,
    BridgeSaturatedError,
    DegenerateDataError,
    JointNeverLoadedError,
    PoorExcitationWarning,
    StuckBridgeError,
)
from berthil.config.calibration_schema import CalibrationConfig
from berthil.drives import DriveSet
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class HeldReading:
    """The bridge readings averaged while the arm was held still at one pose with one
    payload at the hand.

    Attributes:
        pose_index: which pose of the procedure (readings of one pose share it).
        payload_mass_kg: mass hung at the hand [kg] (0: unloaded).
        q_rad: mean joint angles over the window [rad], shape (4,).
        bridge_counts: mean bridge reading [counts], shape (4,).
        bridge_counts_std: standard deviation of the single readings [counts], (4,).
        n_samples: number of readings averaged.
    """

    pose_index: int
    payload_mass_kg: float
    q_rad: FloatArray
    bridge_counts: FloatArray
    bridge_counts_std: FloatArray
    n_samples: int

    @classmethod
    def from_samples(
        cls,
        pose_index: int,
        payload_mass_kg: float,
        q_rad: npt.ArrayLike,
        bridge_counts: npt.ArrayLike,
    ) -> HeldReading:
        """Average a window of per-cycle samples, shapes (n, 4) each."""
        q = np.asarray(q_rad, dtype=np.float64)
        c = np.asarray(bridge_counts, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != 4 or c.shape != q.shape or q.shape[0] < 1:
            raise ValueError(
                f"q_rad and bridge_counts must both have shape (n >= 1, 4), "
                f"got {q.shape} and {c.shape}"
            )
        std = c.std(axis=0, ddof=1) if c.shape[0] > 1 else np.zeros(4)
        return cls(
            pose_index=pose_index,
            payload_mass_kg=float(payload_mass_kg),
            q_rad=q.mean(axis=0),
            bridge_counts=c.mean(axis=0),
            bridge_counts_std=std,
            n_samples=int(q.shape[0]),
        )


@dataclass(frozen=True, slots=True)
class BridgeFitSettings:
    """The checks' thresholds (``calibration`` section of the config).

    Attributes:
        excitation_warn_n_m: per joint, warn when the weights changed its torque by less
            than this [N·m], shape (4,).
        never_loaded_n_m: a joint whose largest torque change from the weights is below
            this is an error [N·m].
        stuck_bridge_counts: a bridge whose mean readings span at most this many counts
            while its torque changes by at least ``never_loaded_n_m`` is stuck [counts].
        min_distinct_poses: fewest distinct poses the fit accepts.
        distinct_pose_rad: two poses are distinct when some joint differs by more [rad].
        adc_max_counts: per joint, the ADC rail [counts], shape (4,); a reading within one
            count of ±rail is saturated.
    """

    excitation_warn_n_m: tuple[float, ...]
    never_loaded_n_m: float
    stuck_bridge_counts: float
    min_distinct_poses: int
    distinct_pose_rad: float
    adc_max_counts: tuple[int, ...]

    @classmethod
    def from_config(cls, config: CalibrationConfig, drives: DriveSet) -> BridgeFitSettings:
        """From ``calibration.fit`` and the drives' ADC ranges."""
        fit = config.fit
        return cls(
            excitation_warn_n_m=fit.excitation_warn_n_m,
            never_loaded_n_m=fit.never_loaded_n_m,
            stuck_bridge_counts=fit.stuck_bridge_counts,
            min_distinct_poses=fit.min_distinct_poses,
            distinct_pose_rad=math.radians(fit.distinct_pose_deg),
            adc_max_counts=tuple(j.bridge.adc_max_count for j in drives.joints),
        )


@dataclass(frozen=True, slots=True)
class JointBridgeFit:
    """One joint's fitted bridge (also the per-joint entry of ``bridge_calibration.yaml``).

    Attributes:
        scale_counts_per_n_m: s [counts/(N·m)].
        scale_standard_error_counts_per_n_m: its standard error.
        offset_counts: o [counts].
        offset_standard_error_counts: its standard error (noise and scale uncertainty;
            not the model error, see the module docstring).
        scale_residual_rms_counts: RMS of the difference fit's residuals [counts].
        offset_residual_rms_counts: RMS of ``c − o − s·τ_model`` over all readings [counts].
        torque_change_max_n_m: largest |Δτ| the weights caused [N·m].
        torque_range_n_m: max − min of the model torque over all readings [N·m].
        n_differences: number of loaded − unloaded differences used for the scale.
    """

    scale_counts_per_n_m: float
    scale_standard_error_counts_per_n_m: float
    offset_counts: float
    offset_standard_error_counts: float
    scale_residual_rms_counts: float
    offset_residual_rms_counts: float
    torque_change_max_n_m: float
    torque_range_n_m: float
    n_differences: int


@dataclass(frozen=True, slots=True)
class BridgeFit:
    """The result of :func:`fit_bridges`.

    Attributes:
        joints: per joint name, in the model's joint order.
        warnings: poorly excited joints.
        pose_index: per reading, shape (N,).
        payload_mass_kg: per reading [kg], shape (N,).
        predicted_torque_n_m: the model torque τ_model at each reading [N·m], (N, 4).
        measured_torque_n_m: ``(c − o)/s`` with the fitted numbers [N·m], (N, 4).
        residual_counts: ``c − o − s·τ_model`` [counts], (N, 4).
        n_poses: number of distinct poses.
    """

    joints: dict[str, JointBridgeFit]
    warnings: tuple[PoorExcitationWarning, ...]
    pose_index: npt.NDArray[np.int64]
    payload_mass_kg: FloatArray
    predicted_torque_n_m: FloatArray
    measured_torque_n_m: FloatArray
    residual_counts: FloatArray
    n_poses: int

    @property
    def scale_counts_per_n_m(self) -> FloatArray:
        """Fitted scales, shape (4,) [counts/(N·m)]."""
        return np.array([j.scale_counts_per_n_m for j in self.joints.values()])

    @property
    def offset_counts(self) -> FloatArray:
        """Fitted offsets, shape (4,) [counts]."""
        return np.array([j.offset_counts for j in self.joints.values()])


def model_torque_n_m(model: ArmModel, q_rad: FloatArray, payload_mass_kg: float) -> FloatArray:
    """Torque through the gauges at rest with a weight at the hand [N·m], shape (4,):
    ``G(q) − m·Jᵀ(q)·g⃗`` (the paper's body torque plus the weight's)."""
    tau = model.gravity(q_rad)
    if payload_mass_kg != 0.0:
        tau = tau - payload_mass_kg * (
            model.jacobian_position(q_rad).T @ model.gravity_in_base_m_per_s2
        )
    return tau


def fit_bridges(
    readings: Sequence[HeldReading], model: ArmModel, settings: BridgeFitSettings
) -> BridgeFit:
    """Fit every joint's bridge scale and offset (method in the module docstring).

    Args:
        readings: held readings; every pose needs one unloaded reading
            (``payload_mass_kg == 0``) and at least one loaded reading overall.
        model: the arm model (kinematics for the scale, gravity for the offset).
        settings: thresholds of the checks.

    Raises:
        BridgeSaturatedError, AllPosesAlikeError, StuckBridgeError,
        JointNeverLoadedError, DegenerateDataError: the data cannot give a fit (the
            error names the joint where one is concerned).
    """
    names = model.joint_names
    if not readings:
        raise DegenerateDataError("no held readings")
    counts = np.stack([np.asarray(r.bridge_counts, dtype=np.float64) for r in readings])
    q = np.stack([np.asarray(r.q_rad, dtype=np.float64) for r in readings])
    mass = np.array([r.payload_mass_kg for r in readings], dtype=np.float64)
    pose = np.array([r.pose_index for r in readings], dtype=np.int64)
    if counts.shape[1] != len(names) or q.shape[1] != len(names):
        raise DegenerateDataError(f"readings must have {len(names)} joints, got {counts.shape}")
    _check_saturation(counts, names, settings.adc_max_counts)
    unloaded = _unloaded_reading_per_pose(pose, mass)
    _check_distinct_poses(q, unloaded, settings)
    tau = np.stack([model_torque_n_m(model, qk, mk) for qk, mk in zip(q, mass, strict=True)])
    loaded = np.flatnonzero(mass != 0.0)
    if loaded.size == 0:
        raise DegenerateDataError("no reading with a weight hung: the scales are undetermined")
    if loaded.size < 2:
        raise DegenerateDataError(
            "only one loaded reading: the scale needs at least two differences to have a"
            " standard error"
        )
    ref = np.array([unloaded[p] for p in pose[loaded]], dtype=np.int64)
    d_counts = counts[loaded] - counts[ref]  # (D, 4)
    d_tau = tau[loaded] - tau[ref]
    joints: dict[str, JointBridgeFit] = {}
    warnings: list[PoorExcitationWarning] = []
    residuals = np.empty_like(counts)
    measured = np.empty_like(counts)
    for i, name in enumerate(names):
        change = float(np.max(np.abs(d_tau[:, i])))
        torque_range = float(np.ptp(tau[:, i]))
        counts_range = float(np.ptp(counts[:, i]))
        moved = max(change, torque_range)
        if moved >= settings.never_loaded_n_m and counts_range <= settings.stuck_bridge_counts:
            raise StuckBridgeError(
                f"bridge readings span only {counts_range:.1f} counts while the model torque"
                f" changes by {moved:.3f} N·m: the bridge is stuck (or disconnected)",
                joint=name,
            )
        if change < settings.never_loaded_n_m:
            raise JointNeverLoadedError(
                f"the weights changed this joint's torque by at most {change:.4f} N·m "
                f"(needs >= {settings.never_loaded_n_m} N·m): its scale is undetermined; "
                "choose poses that load it",
                joint=name,
            )
        line = _fit_line(name, counts[:, i], tau[:, i], d_counts[:, i], d_tau[:, i])
        fit = JointBridgeFit(
            scale_counts_per_n_m=line.scale,
            scale_standard_error_counts_per_n_m=line.scale_se,
            offset_counts=line.offset,
            offset_standard_error_counts=line.offset_se,
            scale_residual_rms_counts=line.scale_residual_rms,
            offset_residual_rms_counts=line.offset_residual_rms,
            torque_change_max_n_m=change,
            torque_range_n_m=torque_range,
            n_differences=int(d_tau.shape[0]),
        )
        joints[name] = fit
        residuals[:, i] = line.residual_counts
        measured[:, i] = (counts[:, i] - line.offset) / line.scale
        if change < settings.excitation_warn_n_m[i]:
            warnings.append(
                PoorExcitationWarning(
                    joint=name,
                    torque_change_n_m=change,
                    threshold_n_m=settings.excitation_warn_n_m[i],
                    scale_relative_standard_error=fit.scale_standard_error_counts_per_n_m
                    / abs(fit.scale_counts_per_n_m),
                )
            )
    return BridgeFit(
        joints=joints,
        warnings=tuple(warnings),
        pose_index=pose,
        payload_mass_kg=mass,
        predicted_torque_n_m=tau,
        measured_torque_n_m=measured,
        residual_counts=residuals,
        n_poses=len(unloaded),
    )


class _Line(NamedTuple):
    scale: float
    scale_se: float
    offset: float
    offset_se: float
    scale_residual_rms: float
    offset_residual_rms: float
    residual_counts: FloatArray


def _fit_line(
    name: str, counts: FloatArray, tau: FloatArray, d_counts: FloatArray, d_tau: FloatArray
) -> _Line:
    """Scale through the origin from the differences, then the offset; see the docstring."""
    sxx = float(d_tau @ d_tau)
    scale = float(d_tau @ d_counts) / sxx
    if scale <= 0.0:
        raise DegenerateDataError(
            f"fitted scale {scale:.3f} counts/(N·m) is not positive: the readings fall when"
            " the torque rises (wiring or sign error)",
            joint=name,
        )
    d_res = d_counts - scale * d_tau
    dof = d_tau.shape[0] - 1
    sigma_d = math.sqrt(float(d_res @ d_res) / dof) if dof >= 1 else 0.0
    scale_se = sigma_d / math.sqrt(sxx)
    resid = counts - scale * tau
    offset = float(np.mean(resid))
    res = resid - offset
    n = counts.shape[0]
    sigma_o2 = float(res @ res) / max(n - 1, 1)
    # var(ô) = var(mean residual) + mean(τ)² var(ŝ)
    offset_se = math.sqrt(sigma_o2 / n + (float(np.mean(tau)) * scale_se) ** 2)
    return _Line(
        scale=scale,
        scale_se=scale_se,
        offset=offset,
        offset_se=offset_se,
        scale_residual_rms=math.sqrt(float(d_res @ d_res) / d_res.shape[0]),
        offset_residual_rms=math.sqrt(float(res @ res) / n),
        residual_counts=res,
    )


def _check_saturation(counts: FloatArray, names: Sequence[str], rails: Sequence[int]) -> None:
    for i, name in enumerate(names):
        rail = float(rails[i])
        hit = np.flatnonzero(np.abs(counts[:, i]) >= rail - 1.0)
        if hit.size:
            raise BridgeSaturatedError(
                f"{hit.size} reading(s) at the ADC rail ±{rails[i]} counts (first: reading "
                f"{int(hit[0])}, {counts[hit[0], i]:.0f} counts): torque outside the bridge's "
                "range, or an open bridge arm",
                joint=name,
            )


def _unloaded_reading_per_pose(pose: npt.NDArray[np.int64], mass: FloatArray) -> dict[int, int]:
    """Pose index → index of its unloaded reading (exactly one per pose)."""
    out: dict[int, int] = {}
    for k, (p, m) in enumerate(zip(pose.tolist(), mass.tolist(), strict=True)):
        if m == 0.0:
            if p in out:
                raise DegenerateDataError(f"pose {p} has more than one unloaded reading")
            out[p] = k
    missing = sorted(set(pose.tolist()) - set(out))
    if missing:
        raise DegenerateDataError(
            f"pose(s) {missing} have no unloaded reading (payload 0 kg) to difference against"
        )
    return out


def _check_distinct_poses(
    q: FloatArray, unloaded: dict[int, int], settings: BridgeFitSettings
) -> None:
    reps: list[FloatArray] = []
    for k in unloaded.values():
        if all(np.max(np.abs(q[k] - r)) > settings.distinct_pose_rad for r in reps):
            reps.append(q[k])
    if len(reps) < settings.min_distinct_poses:
        raise AllPosesAlikeError(
            f"only {len(reps)} distinct pose(s) among {len(unloaded)} (poses closer than "
            f"{math.degrees(settings.distinct_pose_rad):.1f}° in every joint count as one); "
            f"the fit needs at least {settings.min_distinct_poses}"
        )
