"""Calibration of the joint torque sensors, the gravity torque of eq. (19), and the
external torque and force (paper, section IV.A). Pure: numpy and the arm model.

* :mod:`~berthil.calibration.bridge` — per joint bridge scale and offset from held poses
  with and without hung weights (:func:`fit_bridges`);
* :mod:`~berthil.calibration.poses` — the held poses (:func:`select_calibration_poses`);
* :mod:`~berthil.calibration.regressor` — W(q) of eq. (19) (:data:`AXIAL` and others);
  :mod:`~berthil.calibration.derivation` — where it comes from;
* :mod:`~berthil.calibration.rls` — φ by recursive least squares, batch reference;
* :mod:`~berthil.calibration.external` — T_ext and F_ext per control cycle;
* :mod:`~berthil.calibration.results` — the result files and :func:`load_calibration`,
  what the controller calls at start;
* the procedures, run on any :class:`~berthil.session.Session` (the session is given;
  import them from their modules): :mod:`~berthil.calibration.procedure` (the held arm,
  moves, settling, readings, the weight operators), :mod:`~berthil.calibration.calibrate`
  (:func:`calibrate_bridges`), :mod:`~berthil.calibration.identify`
  (:func:`identify_gravity`), :mod:`~berthil.calibration.force_check` (known pushes);
  :mod:`~berthil.calibration.plots` draws the PNGs (matplotlib, imported when it draws).
"""

from __future__ import annotations

from berthil.calibration.bridge import (
    BridgeFit,
    BridgeFitSettings,
    HeldReading,
    JointBridgeFit,
    fit_bridges,
    model_torque_n_m,
)
from berthil.calibration.errors import (
    AllPosesAlikeError,
    BridgeSaturatedError,
    CalibrationError,
    CalibrationFileError,
    DegenerateDataError,
    JointNeverLoadedError,
    PoorExcitationWarning,
    RankDeficientError,
    StuckBridgeError,
)
from berthil.calibration.external import (
    ExternalForceEstimate,
    ExternalForceEstimator,
    ExternalForceValues,
    ForceInverse,
    dead_zone,
    force_from_torque,
)
from berthil.calibration.poses import (
    CalibrationPoses,
    PoseSelectionSettings,
    select_calibration_poses,
)
from berthil.calibration.regressor import (
    AXIAL,
    GENERAL,
    MONOMIAL,
    GravityRegressor,
    regressor_by_name,
)
from berthil.calibration.results import (
    BridgeCalibrationRecord,
    GravityParametersRecord,
    LoadedCalibration,
    ResultPaths,
    load_bridge_calibration,
    load_calibration,
    load_gravity_parameters,
)
from berthil.calibration.rls import (
    BatchFit,
    Conditioning,
    RecursiveLeastSquares,
    RlsStep,
    batch_least_squares,
    regressor_conditioning,
)

__all__ = [
    "AXIAL",
    "GENERAL",
    "MONOMIAL",
    "AllPosesAlikeError",
    "BatchFit",
    "BridgeCalibrationRecord",
    "BridgeFit",
    "BridgeFitSettings",
    "BridgeSaturatedError",
    "CalibrationError",
    "CalibrationFileError",
    "CalibrationPoses",
    "Conditioning",
    "DegenerateDataError",
    "ExternalForceEstimate",
    "ExternalForceEstimator",
    "ExternalForceValues",
    "ForceInverse",
    "GravityParametersRecord",
    "GravityRegressor",
    "HeldReading",
    "JointBridgeFit",
    "JointNeverLoadedError",
    "LoadedCalibration",
    "PoorExcitationWarning",
    "PoseSelectionSettings",
    "RankDeficientError",
    "RecursiveLeastSquares",
    "ResultPaths",
    "RlsStep",
    "StuckBridgeError",
    "batch_least_squares",
    "dead_zone",
    "fit_bridges",
    "force_from_torque",
    "load_bridge_calibration",
    "load_calibration",
    "load_gravity_parameters",
    "model_torque_n_m",
    "regressor_by_name",
    "regressor_conditioning",
    "select_calibration_poses",
]
