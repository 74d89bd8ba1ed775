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
from berthil.config import load_config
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
