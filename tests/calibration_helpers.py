"""Synthetic calibration data from the arm model, for the calibration tests (no bus).

The bridges read ``round(offset + scale · τ + noise)`` as the emulator's sensors do, with
``τ = G_plant(q) − m Jᵀ g⃗`` at rest; the "plant" may be a model other than the one the
fit uses (model error).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from berthil.calibration import BridgeFitSettings, HeldReading, model_torque_n_m
from berthil.config import BerthilConfig, load_config
from berthil.drives import DriveSet
from berthil.model import ArmModel
from berthil.paths import ARM_MODEL_PATH

FloatArray = npt.NDArray[np.float64]

#: A plausible true calibration (nominal ± a few %), joint order.
TRUE_SCALE = np.array([671.3, 640.2, 1345.8, 1279.4])
TRUE_OFFSET = np.array([-212.4, 87.9, 260.1, -35.6])
NOISE_SIGMA_COUNTS = 2.0


def fit_settings() -> BridgeFitSettings:
    """The default config's fit settings."""
    return BridgeFitSettings.from_config(load_config().calibration, DriveSet.load())


def perturbed_model(
    mass_scale: dict[int, float], com_shift_m: dict[int, float] | None = None
) -> ArmModel:
    """The model file with joint body ``j`` (1-based pinocchio joint index) scaled in mass
    by ``mass_scale[j]`` and its centre of mass moved along the link axis (z) by
    ``com_shift_m[j]`` — the family the axial W(q) is exact for."""
    model = pin.buildModelFromMJCF(str(ARM_MODEL_PATH))
    shift = com_shift_m or {}
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        k = mass_scale.get(j, 1.0)
        lever = np.array(inertia.lever)
        lever[2] += shift.get(j, 0.0)
        model.inertias[j] = pin.Inertia(inertia.mass * k, lever, np.array(inertia.inertia) * k)
    return ArmModel(model, source="perturbed test model")


def synthetic_readings(
    plant: ArmModel,
    poses_rad: FloatArray,
    weights_kg: Sequence[float],
    *,
    seed: int,
    scale: FloatArray = TRUE_SCALE,
    offset: FloatArray = TRUE_OFFSET,
    noise_sigma_counts: float = NOISE_SIGMA_COUNTS,
    n_samples: int = 100,
) -> list[HeldReading]:
    """Held readings at each pose, unloaded then with each weight."""
    rng = np.random.default_rng(seed)
    out: list[HeldReading] = []
    for p, q in enumerate(poses_rad):
        for m in (0.0, *weights_kg):
            tau = model_torque_n_m(plant, q, m)
            noise = noise_sigma_counts * rng.standard_normal((n_samples, 4))
            counts = np.rint(offset + scale * tau + noise)
            out.append(HeldReading.from_samples(p, m, np.tile(q, (n_samples, 1)), counts))
    return out


#: Lean procedure settings for the tests against the lock-step emulator (one weight, four
#: poses, short windows, faster moves): a calibration in ~10 s of arm time instead of 35.
LEAN_PROCEDURE = (
    "calibration.weights_kg=[2.0]",
    "calibration.poses.count=4",
    "calibration.procedure.average_cycles=20",
    "calibration.procedure.max_speed_deg_per_s=90",
    "calibration.procedure.stop_hold_s=0.05",
    "calibration.identification.waypoints=8",
    "calibration.identification.validation_poses=3",
    "calibration.identification.max_speed_deg_per_s=90",
    "calibration.identification.samples_per_waypoint=20",
)


def plant_gravity_n_m(cfg: BerthilConfig, q_rad: FloatArray) -> FloatArray:
    """The emulated plant's own gravity torque (its model error included) at poses
    ``q_rad`` (n, 4) [N·m], (n, 4): MuJoCo's bias force at zero velocity — what the
    gauges read at rest with nothing touching the hand."""
    import mujoco

    from berthil.emulator.plant import ArmPlant

    plant = ArmPlant(cfg.emulator, DriveSet.load(), 1.0 / cfg.bus.control_rate_hz)
    data = mujoco.MjData(plant.mj_model)
    out = np.empty((len(q_rad), 4))
    for k, q in enumerate(q_rad):
        data.qpos[:] = q
        data.qvel[:] = 0.0
        mujoco.mj_forward(plant.mj_model, data)
        out[k] = data.qfrc_bias
    return out
