"""The model terms one control cycle needs, from one lean pinocchio pass, as Python floats.

:meth:`ArmModel.evaluate <berthil.model.arm.ArmModel.evaluate>` computes every term of
eqs. (1)-(2) (M, V q̇, J̇ q̇, A, J̄ ...) and hands each back as a fresh numpy array in a
dataclass: about 20 small numpy temporaries, each costing about as much as a whole
pinocchio call on this 4-joint arm (0.3-1 µs). The control law of eqs. (3)-(18) needs
only X, J, G, ∂G/∂q and M⁻¹ (A and J̄ follow from J and M⁻¹ in closed form), and does its
3- and 4-vector arithmetic faster on Python floats than numpy does on tiny arrays. So
:class:`CycleTerms` runs exactly the pinocchio algorithms those terms need, on its own
scratch ``Data``, and converts each result once with ``tolist()``.

Conventions as in :mod:`berthil.model.arm`: base frame fixed in the shoulder, joint order
:data:`~berthil.model.arm.JOINT_NAMES`, SI units.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from berthil.model.arm import ArmModel

FloatArray = npt.NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class CycleTerms:
    """X, J, G, ∂G/∂q and M⁻¹ at one configuration, as lists of Python floats.

    After :meth:`update` the attributes hold (all in the base frame, SI units):

    * ``x``: end-effector position X [m], 3 floats;
    * ``jac``: position Jacobian J [m/rad], 3 rows of 4 floats (``jac[i][j]`` = ∂X_i/∂q_j);
    * ``g``: generalized gravity G [N·m], 4 floats (holding torque is +G);
    * ``dg``: ∂G/∂q [N·m/rad], 4 rows of 4 floats (``dg[i][j]`` = ∂G_i/∂q_j);
    * ``minv``: M⁻¹ [1/(kg·m²)], 4 rows of 4 floats, exactly symmetric.

    Each ``update`` rebinds the attributes to new lists (a caller may keep the old ones).
    Owns one pinocchio ``Data``: one instance per thread.
    """

    __slots__ = ("_data", "_fid", "_model", "dg", "g", "jac", "minv", "x")

    def __init__(self, arm: ArmModel) -> None:
        self._model = arm.pinocchio_model
        self._data = self._model.createData()
        self._fid = arm.end_effector_frame_id
        self.x: list[float] = [0.0] * 3
        self.jac: list[list[float]] = [[0.0] * 4 for _ in range(3)]
        self.g: list[float] = [0.0] * 4
        self.dg: list[list[float]] = [[0.0] * 4 for _ in range(4)]
        self.minv: list[list[float]] = [[0.0] * 4 for _ in range(4)]

    def update(self, q_rad: FloatArray) -> None:
        """Evaluate every term at ``q_rad``: float64 array of shape (4,) [rad], joint order.

        Five pinocchio algorithms: joint Jacobians (with forward kinematics), the frame's
        placement, generalized gravity, its derivative, and M⁻¹ (articulated-body
        algorithm, no mass matrix and no factorisation in Python).
        """
        model, data, fid = self._model, self._data, self._fid
        pin.computeJointJacobians(model, data, q_rad)  # oMi and data.J at q
        pin.updateFramePlacement(model, data, fid)
        self.x = data.oMf[fid].translation.tolist()
        self.jac = pin.getFrameJacobian(model, data, fid, _LWA)[:3].tolist()
        self.g = pin.computeGeneralizedGravity(model, data, q_rad).tolist()
        self.dg = pin.computeGeneralizedGravityDerivatives(model, data, q_rad).tolist()
        # M⁻¹ is symmetric; pinocchio only guarantees its upper triangle.
        (m00, m01, m02, m03), (_, m11, m12, m13), (_, _, m22, m23), (_, _, _, m33) = (
            pin.computeMinverse(model, data, q_rad).tolist()
        )
        self.minv = [
            [m00, m01, m02, m03],
            [m01, m11, m12, m13],
            [m02, m12, m22, m23],
            [m03, m13, m23, m33],
        ]
