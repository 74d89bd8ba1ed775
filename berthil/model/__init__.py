"""Rigid-body model of the BERT II arm (pinocchio + numpy only, no MuJoCo)."""

from __future__ import annotations

from berthil.model.arm import (
    END_EFFECTOR_FRAME,
    JOINT_NAMES,
    NEUTRAL_POSE_DEG,
    ArmModel,
    ArmQuantities,
    SingularConfigurationError,
)

__all__ = [
    "END_EFFECTOR_FRAME",
    "JOINT_NAMES",
    "NEUTRAL_POSE_DEG",
    "ArmModel",
    "ArmQuantities",
    "SingularConfigurationError",
]
