"""The held poses of the bridge calibration: every joint loaded by the hung weights.

A weight ``m`` at the hand changes joint i's torque by ``Δτ_i = m·g·J_z,i(q)`` (the
z row of the position Jacobian), so a pose loads joint i when the hand moves up or down
as that joint turns. Humeral rotation moves the hand vertically only with the elbow
bent and the upper arm away from vertical, the elbow when the forearm is not vertical,
and so on: no single pose loads all four joints well, and the published neutral pose
has its abduction on the +45° limit.

:func:`select_calibration_poses` picks the poses from a grid over the joint ranges
shrunk by a margin (≥ 3° inside every limit):

1. keep the grid poses where every joint's torque, unloaded and with each weight, stays
   within ``torque_limit_fraction`` of the joint's torque limit (drive current limit or
   bridge range, whichever is lower), so the hold law can hold it and the bridge can
   read it;
2. greedily add the pose that most increases ``Σ_i log(ε + Σ_poses (Δτ_i / Δτ_i,best)²)``
   (each joint's loading normalised by the best any kept pose achieves, a log so that
   no joint is left out), among poses at least ``min_separation_rad`` away (in some
   joint) from those already chosen;
3. order them as a nearest-neighbour tour from the start pose, to keep the moves short.

Pure: numpy and the arm model.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import CalibrationError
from berthil.config.calibration_schema import CalibrationConfig
from berthil.drives import DriveSet
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]

#: Keeps a joint's term of the objective finite before it is loaded at all.
_EPS = 1e-3


@dataclass(frozen=True, slots=True)
class PoseSelectionSettings:
    """How the calibration poses are chosen.

    Attributes:
        n_poses: number of poses.
        margin_rad: every joint at least this far inside its limits [rad].
        grid_levels: candidate values per joint (evenly spaced over the shrunk range).
        weights_kg: the weights that will be hung [kg]; the heaviest sets the loading.
        torque_limit_n_m: per joint, the largest torque to hold and read [N·m], (4,).
        torque_limit_fraction: the poses keep every |τ| below this fraction of the limit.
        min_separation_rad: a new pose differs from each chosen one by more than this
            in at least one joint [rad].
    """

    n_poses: int
    margin_rad: float
    grid_levels: int
    weights_kg: tuple[float, ...]
    torque_limit_n_m: tuple[float, ...]
    torque_limit_fraction: float
    min_separation_rad: float

    @classmethod
    def from_config(cls, config: CalibrationConfig, drives: DriveSet) -> PoseSelectionSettings:
        """From ``calibration.poses`` and ``weights_kg``; the torque limit of each joint is
        the lower of its drive's (current limit × k_t × gear) and its bridge's range."""
        poses = config.poses
        return cls(
            n_poses=poses.count,
            margin_rad=math.radians(poses.margin_deg),
            grid_levels=poses.grid_levels,
            weights_kg=config.weights_kg,
            torque_limit_n_m=tuple(
                min(j.max_torque_n_m, j.bridge.measurable_torque_n_m) for j in drives.joints
            ),
            torque_limit_fraction=poses.torque_limit_fraction,
            min_separation_rad=math.radians(poses.min_separation_deg),
        )


@dataclass(frozen=True, slots=True)
class CalibrationPoses:
    """The chosen poses and what they achieve.

    Attributes:
        joint_names: model order.
        poses_rad: shape (n, 4) [rad], in visiting order.
        torque_change_n_m: per pose and joint, the torque change of the heaviest weight
            [N·m], shape (n, 4).
        torque_n_m: per pose, weight (0 kg first, then ``weights_kg``) and joint, the
            torque through the gauges at rest [N·m], shape (n, 1 + len(weights), 4).
        weights_kg: the weights, as in the settings [kg].
    """

    joint_names: tuple[str, ...]
    poses_rad: FloatArray
    torque_change_n_m: FloatArray
    torque_n_m: FloatArray
    weights_kg: tuple[float, ...]

    @property
    def torque_change_max_n_m(self) -> FloatArray:
        """Per joint, the largest |Δτ| of the heaviest weight over the poses [N·m], (4,)."""
        return np.asarray(np.max(np.abs(self.torque_change_n_m), axis=0), dtype=np.float64)

    @property
    def torque_range_n_m(self) -> FloatArray:
        """Per joint, max − min of the torque over all poses and weights [N·m], (4,)."""
        t = self.torque_n_m.reshape(-1, self.torque_n_m.shape[-1])
        return np.asarray(np.ptp(t, axis=0), dtype=np.float64)

    def report(self) -> str:
        """A small table: per joint the torque change and range achieved."""
        lines = [f"{'joint':<20} {'max |Δτ| [N·m]':>15} {'range [N·m]':>12}"]
        for name, d, r in zip(
            self.joint_names, self.torque_change_max_n_m, self.torque_range_n_m, strict=True
        ):
            lines.append(f"{name:<20} {d:>15.3f} {r:>12.3f}")
        return "\n".join(lines)


def torque_with_weights(
    model: ArmModel, q_rad: FloatArray, weights_kg: Sequence[float]
) -> FloatArray:
    """Gauge torques at rest at ``q_rad``, unloaded then with each weight [N·m],
    shape (1 + len(weights), 4): ``G(q) − m·Jᵀ g⃗``."""
    g = model.gravity(q_rad)
    per_kg = -(model.jacobian_position(q_rad).T @ model.gravity_in_base_m_per_s2)
    return np.stack([g] + [g + m * per_kg for m in weights_kg])


def select_calibration_poses(
    model: ArmModel,
    settings: PoseSelectionSettings,
    start_q_rad: npt.ArrayLike | None = None,
) -> CalibrationPoses:
    """Choose the calibration poses (method in the module docstring).

    Args:
        model: the arm model.
        settings: what to choose.
        start_q_rad: where the arm starts [rad], shape (4,) (default: the neutral pose)
            — only the visiting order depends on it.

    Raises:
        CalibrationError: the settings leave too few admissible poses.
    """
    if not settings.weights_kg:
        raise CalibrationError("pose selection needs at least one weight")
    if settings.n_poses < 1 or settings.grid_levels < 2:
        raise CalibrationError(
            f"need n_poses >= 1 and grid_levels >= 2, got {settings.n_poses}, "
            f"{settings.grid_levels}"
        )
    lo = model.lower_limits_rad + settings.margin_rad
    hi = model.upper_limits_rad - settings.margin_rad
    if np.any(lo >= hi):
        raise CalibrationError(
            f"margin {math.degrees(settings.margin_rad):.1f}° leaves no range for some joint"
        )
    axes = [np.linspace(lo[j], hi[j], settings.grid_levels) for j in range(model.nq)]
    grid = np.array(list(itertools.product(*axes)), dtype=np.float64)
    torques = np.stack([torque_with_weights(model, q, settings.weights_kg) for q in grid])
    limit = settings.torque_limit_fraction * np.asarray(settings.torque_limit_n_m)
    feasible = np.all(np.abs(torques) <= limit, axis=(1, 2))
    heaviest = int(np.argmax(settings.weights_kg)) + 1
    change = torques[:, heaviest, :] - torques[:, 0, :]  # (N, 4)
    cand = np.flatnonzero(feasible)
    if cand.size < settings.n_poses:
        raise CalibrationError(
            f"only {cand.size} grid poses keep every joint within "
            f"{settings.torque_limit_fraction:.0%} of its torque limit with "
            f"{max(settings.weights_kg)} kg hung; need {settings.n_poses}"
        )
    best = np.max(np.abs(change[cand]), axis=0)
    norm = (change / np.where(best > 0.0, best, 1.0)) ** 2
    chosen: list[int] = []
    info = np.zeros(model.nq)
    for _ in range(settings.n_poses):
        score = np.sum(np.log(_EPS + info + norm[cand]), axis=1)
        for k in chosen:
            close = np.all(np.abs(grid[cand] - grid[k]) <= settings.min_separation_rad, axis=1)
            score[close] = -np.inf
        pick = int(np.argmax(score))
        if not np.isfinite(score[pick]):
            raise CalibrationError(
                f"only {len(chosen)} admissible poses are at least "
                f"{math.degrees(settings.min_separation_rad):.1f}° apart; need "
                f"{settings.n_poses}"
            )
        chosen.append(int(cand[pick]))
        info = info + norm[cand[pick]]
    start = (
        np.clip(model.neutral_pose_rad, lo, hi)
        if start_q_rad is None
        else np.asarray(start_q_rad, dtype=np.float64)
    )
    order = nearest_neighbour_tour(grid[chosen], start)
    idx = [chosen[k] for k in order]
    return CalibrationPoses(
        joint_names=model.joint_names,
        poses_rad=grid[idx],
        torque_change_n_m=change[idx],
        torque_n_m=torques[idx],
        weights_kg=tuple(settings.weights_kg),
    )


def nearest_neighbour_tour(points: FloatArray, start: npt.ArrayLike) -> list[int]:
    """Visiting order of ``points`` (n, 4) from ``start`` (4,): always the closest
    unvisited point in the max-norm (the slowest joint sets a move's duration)."""
    left = list(range(points.shape[0]))
    order: list[int] = []
    here = np.asarray(start, dtype=np.float64)
    while left:
        k = min(left, key=lambda i: float(np.max(np.abs(points[i] - here))))
        order.append(k)
        left.remove(k)
        here = points[k]
    return order
