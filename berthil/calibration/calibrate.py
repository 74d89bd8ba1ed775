"""The bridge calibration procedure (``berthil calibrate``): held poses, hung weights, fit.

For each pose (:func:`~berthil.calibration.poses.select_calibration_poses`, visiting
order from where the arm is): move there slowly under the hold law, settle, read
unloaded; then for each weight: the operator takes the previous one off and hangs it
(the arm held meanwhile; the hold law then feeds it forward), settle, read; finally the
last weight comes off. Each reading averages ``procedure.average_cycles`` cycles of ok
feedback (:meth:`HeldArm.measure <berthil.calibration.procedure.HeldArm.measure>`).
Then :func:`~berthil.calibration.bridge.fit_bridges`, whose typed errors (stuck bridge,
joint never loaded, all poses alike, saturation) refuse degenerate data.

Pure: runs on the :class:`~berthil.calibration.procedure.HeldArm` it is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np
import numpy.typing as npt

from berthil.calibration.bridge import BridgeFit, BridgeFitSettings, HeldReading, fit_bridges
from berthil.calibration.errors import CalibrationError
from berthil.calibration.poses import PoseSelectionSettings, select_calibration_poses
from berthil.calibration.procedure import (
    ArmStats,
    HeldArm,
    Progress,
    ProgressFn,
    WeightChange,
    WeightOperator,
)
from berthil.calibration.results import BridgeCalibrationRecord, bridge_record_from_fit
from berthil.config.calibration_schema import CalibrationConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BridgeCalibrationRun:
    """What :func:`calibrate_bridges` did and found.

    Attributes:
        fit: the bridge fit (scales, offsets, standard errors, residuals, warnings).
        readings: every held reading, in the order taken.
        poses_rad: the poses, in visiting order [rad], shape (n, 4).
        weights_kg: the weights hung at each pose [kg].
        stats: cycles, saturations, degraded cycles, retries.
        duration_s: time the procedure took, in control cycles [s].
    """

    fit: BridgeFit
    readings: tuple[HeldReading, ...]
    poses_rad: FloatArray
    weights_kg: tuple[float, ...]
    stats: ArmStats
    duration_s: float

    def record(
        self,
        *,
        robot: str,
        created_utc: datetime,
        emulator_seed: int | None,
        emulator_plant_id: str | None = None,
    ) -> BridgeCalibrationRecord:
        """The content of ``bridge_calibration.yaml`` for this run (``emulator_plant_id``:
        :func:`~berthil.calibration.results.emulated_plant_id` against the emulator)."""
        return bridge_record_from_fit(
            self.fit,
            robot=robot,
            created_utc=created_utc,
            emulator_seed=emulator_seed,
            weights_kg=self.weights_kg,
            emulator_plant_id=emulator_plant_id,
        )


def calibrate_bridges(
    arm: HeldArm,
    operator: WeightOperator,
    config: CalibrationConfig,
    *,
    poses_rad: npt.ArrayLike | None = None,
    progress: ProgressFn | None = None,
) -> BridgeCalibrationRun:
    """Run the bridge calibration (module docstring) and fit.

    Args:
        arm: the held arm.
        operator: hangs and removes the weights.
        config: the ``calibration`` section (weights, poses, fit checks).
        poses_rad: the poses to use [rad], shape (n, 4); default: chosen by
            :func:`select_calibration_poses` from ``config.poses``, starting where the
            arm is held.
        progress: called after every reading.

    Raises:
        ProcedureError (and subclasses): the arm could not be run as asked.
        DegenerateDataError (and subclasses): the data give no fit.
    """
    model = arm.model
    drives = arm.session.drives
    weights = tuple(float(w) for w in config.weights_kg)
    if poses_rad is None:
        poses = select_calibration_poses(
            model, PoseSelectionSettings.from_config(config, drives), start_q_rad=arm.target_rad
        ).poses_rad
    else:
        poses = np.asarray(poses_rad, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != model.nq or poses.shape[0] < 1:
            raise CalibrationError(f"poses must have shape (n >= 1, {model.nq}), got {poses.shape}")
    for q in poses:
        arm.check_target(q)  # every pose inside the margin before anything moves
    fit_settings = BridgeFitSettings.from_config(config, drives)
    n_poses = poses.shape[0]
    total = n_poses * (1 + len(weights))
    t0 = arm.time_s
    readings: list[HeldReading] = []

    def read(pose: int, mass_kg: float) -> None:
        q, counts = arm.measure()
        readings.append(HeldReading.from_samples(pose, mass_kg, q, counts))
        if progress is not None:
            what = f"{mass_kg:g} kg" if mass_kg else "unloaded"
            progress(
                Progress("calibrate", len(readings), total, f"pose {pose + 1}/{n_poses}, {what}")
            )

    def change(pose: int, from_kg: float, to_kg: float) -> None:
        operator.begin(WeightChange(from_kg, to_kg, pose, n_poses))
        arm.hold_until(operator.done)
        arm.payload_kg = to_kg
        arm.settle()

    try:
        for p, q in enumerate(poses):
            if progress is not None:
                progress(
                    Progress("calibrate", len(readings), total, f"moving to pose {p + 1}/{n_poses}")
                )
            arm.move_to(q)
            read(p, 0.0)
            hung = 0.0
            for w in weights:
                change(p, hung, w)
                hung = w
                read(p, w)
            change(p, hung, 0.0)
    finally:
        left_kg = operator.close()
        if left_kg is not None:
            arm.payload_kg = left_kg  # else: keep feeding forward what was hung last
    fit = fit_bridges(readings, model, fit_settings)
    return BridgeCalibrationRun(
        fit=fit,
        readings=tuple(readings),
        poses_rad=poses,
        weights_kg=weights,
        stats=arm.stats,
        duration_s=arm.time_s - t0,
    )
