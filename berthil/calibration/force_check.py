"""Known pushes at held poses: how well T_ext and F_ext are estimated (section IV.A).

The check the acceptance tests and ``tools/compare_force_inverses.py`` share: at each
case the arm is moved to a pose and held; a window of cycles is recorded without a
push (what the estimator reports when nothing touches the hand), then a known
constant force is applied to the hand, the arm settles under it and a second window
is recorded, with the force the world really applied. The windows are kept raw
(angles and bridge counts per cycle), so any estimator — SVD, plain or damped
pseudo-inverse, other dead zones — is evaluated afterwards on the same data
(:func:`evaluate_pushes`): per cycle ``estimate(q, counts, J(q))``, then the mean over
the window against the truth.

Against the emulator the force comes from its world (``World.push``) and the truth from
``GroundTruth.f_ext_paper_n``; both are passed in, so this module stays pure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from berthil.calibration.errors import CalibrationError
from berthil.calibration.external import ExternalForceEstimator
from berthil.calibration.identify import random_feasible_poses
from berthil.calibration.poses import nearest_neighbour_tour
from berthil.calibration.procedure import HeldArm, Progress, ProgressFn
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PushCase:
    """One known push.

    Attributes:
        pose_rad: where the arm is held [rad], shape (4,).
        force_on_hand_n: the force applied ON the hand, base frame [N], shape (3,).
        group: a label for tables (e.g. ``"general"``, ``"near elbow-straight"``).
    """

    pose_rad: FloatArray
    force_on_hand_n: FloatArray
    group: str


@dataclass(frozen=True, slots=True)
class PushRecord:
    """The raw windows of one case.

    Attributes:
        case: the push.
        q_free_rad, counts_free: the window without the push, shapes (n, 4).
        q_pushed_rad, counts_pushed: the window with it, shapes (n, 4).
        f_ext_true_n: the paper's F_ext the world really applied (−force on the hand)
            during the pushed window [N], shape (3,).
    """

    case: PushCase
    q_free_rad: FloatArray
    counts_free: FloatArray
    q_pushed_rad: FloatArray
    counts_pushed: FloatArray
    f_ext_true_n: FloatArray


@dataclass(frozen=True, slots=True)
class PushGroup:
    """A set of cases with the elbow in a band: ``min_elbow_deg <= |elbow| <= max_elbow_deg``.

    Attributes:
        label: the group's name in tables.
        count: how many cases.
        min_elbow_deg, max_elbow_deg: the band [deg] (elbow-straight is 0°: the hand cannot
            feel a force along the arm there, σ_min(J) ≈ 0.136 m · |sin elbow|).
    """

    label: str
    count: int
    min_elbow_deg: float
    max_elbow_deg: float


#: The acceptance's cases: anywhere, and near (not at) elbow-straight.
DEFAULT_PUSH_GROUPS = (
    PushGroup("general", 12, 20.0, 90.0),
    PushGroup("near elbow-straight", 8, 10.0, 20.0),
)


def push_cases(
    model: ArmModel,
    groups: Sequence[PushGroup],
    *,
    force_range_n: tuple[float, float],
    margin_rad: float,
    torque_limit_n_m: Sequence[float],
    seed: int,
) -> list[PushCase]:
    """Seeded cases per group: random poses ``margin_rad`` inside the limits with the
    elbow in the group's band (its sign random), each with a push of a random magnitude
    in ``force_range_n`` along ±x, ±y or ±z; in a nearest-neighbour visiting order."""
    rng = np.random.default_rng(seed)
    limit = np.asarray(torque_limit_n_m, dtype=np.float64)
    elbow_max = float(model.upper_limits_rad[3]) - margin_rad
    poses: list[FloatArray] = []
    labels: list[str] = []
    for g in groups:
        lo = math.radians(g.min_elbow_deg)
        hi = min(math.radians(g.max_elbow_deg), elbow_max)
        if not 0.0 <= lo <= hi:
            raise CalibrationError(
                f"push group {g.label!r}: elbow band [{g.min_elbow_deg}, {g.max_elbow_deg}]°"
                " is empty inside the limits"
            )
        found = 0
        for _ in range(1000 * max(g.count, 1)):
            if found == g.count:
                break
            q = random_feasible_poses(model, 1, rng, margin_rad=margin_rad, torque_limit_n_m=limit)[
                0
            ]
            q[3] = rng.choice([-1.0, 1.0]) * rng.uniform(lo, hi)
            if np.all(np.abs(model.gravity(q)) <= limit):
                poses.append(q)
                labels.append(g.label)
                found += 1
        else:
            raise CalibrationError(f"push group {g.label!r}: too few poses within the limits")
    cases = []
    for q, label in zip(poses, labels, strict=True):
        f = np.zeros(3)
        f[int(rng.integers(3))] = rng.choice([-1.0, 1.0]) * rng.uniform(*force_range_n)
        cases.append(PushCase(q, f, label))
    if not cases:
        return cases
    order = nearest_neighbour_tour(np.array(poses), poses[0])
    return [cases[k] for k in order]


def record_pushes(
    arm: HeldArm,
    cases: Sequence[PushCase],
    hooks: PushHooks,
    *,
    window_cycles: int | None = None,
    max_speed_rad_per_s: float | None = None,
    progress: ProgressFn | None = None,
) -> list[PushRecord]:
    """Hold each case's pose, record a free window, push, settle, record a pushed window.

    Args:
        arm: the held arm.
        cases: the pushes.
        hooks: ``apply_force(f)`` puts a constant force ON the hand [N] (3,) and returns a
            handle, ``remove_force(handle)`` takes it off, ``f_ext_truth()`` is the paper's
            F_ext the world applies now [N] (3,) (truth, for scoring only).
        window_cycles: cycles per window (default ``procedure.average_cycles``).
        max_speed_rad_per_s: peak joint speed of the moves between the cases (default
            ``procedure.max_speed_deg_per_s``).
    """
    out: list[PushRecord] = []
    for k, case in enumerate(cases):
        if progress is not None:
            progress(Progress("push", k, len(cases), f"push {k + 1}/{len(cases)} ({case.group})"))
        arm.move_to(case.pose_rad, max_speed_rad_per_s=max_speed_rad_per_s)
        q_free, c_free = arm.measure(window_cycles)
        handle = hooks.apply_force(np.asarray(case.force_on_hand_n, dtype=np.float64))
        try:
            arm.settle()
            q_push, c_push = arm.measure(window_cycles)
            truth = np.array(hooks.f_ext_truth(), dtype=np.float64)
        finally:
            hooks.remove_force(handle)
        out.append(PushRecord(case, q_free, c_free, q_push, c_push, truth))
    return out


class PushHooks(NamedTuple):
    """How :func:`record_pushes` pushes the hand and reads the truth."""

    apply_force: Callable[[FloatArray], Any]
    remove_force: Callable[[Any], None]
    f_ext_truth: Callable[[], FloatArray]


def emulator_push_hooks(session: Any) -> PushHooks:
    """The hooks for a lock-step session: ``session.world.push`` / ``release`` and
    ``session.truth().f_ext_paper_n``."""
    return PushHooks(
        apply_force=lambda f: session.world.push(f),
        remove_force=lambda ev: session.world.release(ev),
        f_ext_truth=lambda: session.truth().f_ext_paper_n,
    )


@dataclass(frozen=True, slots=True)
class PushEvaluation:
    """One estimator on the recorded pushes (arrays over the cases, in their order).

    Attributes:
        f_ext_true_n: truth [N], shape (k, 3).
        f_ext_n: mean over the pushed window of the per-cycle estimates [N], (k, 3).
        f_ext_cycle_std_n: per-cycle spread (norm of the per-axis std) [N], (k,).
        free_force_n: mean per-cycle |F_ext| in the free window (no push) [N], (k,).
        min_singular_value_m_per_rad: σ_min(J) at the pushed pose [m/rad], (k,).
        n_dropped: directions the inverse dropped (pushed window, most frequent), (k,).
        groups: the cases' labels.
    """

    f_ext_true_n: FloatArray
    f_ext_n: FloatArray
    f_ext_cycle_std_n: FloatArray
    free_force_n: FloatArray
    min_singular_value_m_per_rad: FloatArray
    n_dropped: npt.NDArray[np.int64]
    groups: tuple[str, ...]

    @property
    def error_n(self) -> FloatArray:
        """|F_est − F_true| per case [N], (k,)."""
        out: FloatArray = np.linalg.norm(self.f_ext_n - self.f_ext_true_n, axis=1)
        return out

    def within(self, relative: float, absolute_n: float) -> npt.NDArray[np.bool_]:
        """Per case: error within ``relative`` × |F_true| or ``absolute_n``."""
        bound = np.maximum(relative * np.linalg.norm(self.f_ext_true_n, axis=1), absolute_n)
        out: npt.NDArray[np.bool_] = self.error_n <= bound
        return out


def evaluate_pushes(
    records: Sequence[PushRecord], estimator: ExternalForceEstimator, model: ArmModel
) -> PushEvaluation:
    """Run ``estimator`` on every cycle of the recorded windows (module docstring)."""
    true, mean, spread, free, smin, dropped = [], [], [], [], [], []
    for r in records:
        pushed = [
            estimator.estimate(q, c, model.jacobian_position(q))
            for q, c in zip(r.q_pushed_rad, r.counts_pushed, strict=True)
        ]
        f = np.array([e.f_ext_n for e in pushed])
        mean.append(f.mean(axis=0))
        spread.append(float(np.linalg.norm(f.std(axis=0))))
        nd = np.array([e.n_dropped for e in pushed])
        dropped.append(int(np.bincount(nd).argmax()))
        free.append(
            float(
                np.mean(
                    [
                        np.linalg.norm(estimator.estimate(q, c, model.jacobian_position(q)).f_ext_n)
                        for q, c in zip(r.q_free_rad, r.counts_free, strict=True)
                    ]
                )
            )
        )
        q_mean = r.q_pushed_rad.mean(axis=0)
        smin.append(float(np.linalg.svd(model.jacobian_position(q_mean), compute_uv=False)[-1]))
        true.append(r.f_ext_true_n)
    return PushEvaluation(
        f_ext_true_n=np.array(true).reshape(-1, 3),
        f_ext_n=np.array(mean).reshape(-1, 3),
        f_ext_cycle_std_n=np.array(spread),
        free_force_n=np.array(free),
        min_singular_value_m_per_rad=np.array(smin),
        n_dropped=np.array(dropped, dtype=np.int64),
        groups=tuple(r.case.group for r in records),
    )
