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
from berthil.model.terms import CycleTerms

__all__ = [
    "END_EFFECTOR_FRAME",
    "JOINT_NAMES",
    "NEUTRAL_POSE_DEG",
    "ArmModel",
    "ArmQuantities",
    "CycleTerms",
    "SingularConfigurationError",
]
