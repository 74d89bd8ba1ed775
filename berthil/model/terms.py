"""The model terms one control cycle needs, from one lean pinocchio pass, as Python floats.

:meth:`ArmModel.evaluate <berthil.model.arm.ArmModel.evaluate>` computes every term of
eqs. (1)-(2) (M, V q̇, J̇ q̇, A, J̄ ...) and hands each back as a fresh numpy array in a
dataclass: about 20 small numpy temporaries, each costing about as much as a whole
pinocchio call on this 4-joint arm (0.3-1 µs). The control law of eqs. (3)-(18) needs
only X, J, G, ∂G/∂q and M (its null-space projector has a closed form in J and M, see
:mod:`berthil.control.law`), and does its 3- and 4-vector arithmetic faster on Python
floats than numpy does on tiny arrays. So :class:`CycleTerms` runs exactly the pinocchio
algorithms those terms need, on its own scratch ``Data``, and converts each result once
with ``tolist()``.

Conventions as in :mod:`berthil.model.arm`: base frame fixed in the shoulder, joint order
:data:`~berthil.model.arm.JOINT_NAMES`, SI units.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from berthil.model.arm import END_EFFECTOR_FRAME, ArmModel, fills_both_triangles

FloatArray = npt.NDArray[np.float64]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class CycleTerms:
    """X, J, G, ∂G/∂q and M at one configuration, as lists of Python floats.

    After :meth:`update` the attributes hold (all in the base frame, SI units):

    * ``x``: end-effector position X [m], 3 floats;
    * ``jac``: position Jacobian J [m/rad], 3 rows of 4 floats (``jac[i][j]`` = ∂X_i/∂q_j);
    * ``g``: generalized gravity G [N·m], 4 floats (holding torque is +G);
    * ``dg``: ∂G/∂q [N·m/rad], 4 rows of 4 floats (``dg[i][j]`` = ∂G_i/∂q_j);
    * ``mass``: M, joint-space inertia with rotor armature [kg·m²], 4 rows of 4 floats,
      exactly symmetric.
    * ``q_list``: the configuration itself, 4 floats [rad] (for the callers' scalar math).

    Each ``update`` rebinds the attributes to new lists (a caller may keep the old ones).
    Owns one pinocchio ``Data``: one instance per thread.
    """

    __slots__ = (
        "_armature",
        "_data",
        "_fid",
        "_full_m",
        "_model",
        "_one_pass",
        "dg",
        "g",
        "jac",
        "mass",
        "q",
        "q_list",
        "x",
    )

    def __init__(self, arm: ArmModel) -> None:
        self._model = arm.pinocchio_model
        self._data = self._model.createData()
        self._fid = arm.end_effector_frame_id
        self._one_pass = gravity_derivative_pass_fills_kinematics(self._model)
        self._full_m = fills_both_triangles(self._model)
        armature = [float(x) for x in self._model.armature]
        # I_a that inverse_dynamics adds itself where rnea leaves it out (older pinocchio)
        self._armature: list[float] | None = (
            armature if any(armature) and not rnea_includes_armature(self._model) else None
        )
        self.x: list[float] = [0.0] * 3
        self.jac: list[list[float]] = [[0.0] * 4 for _ in range(3)]
        self.g: list[float] = [0.0] * 4
        self.dg: list[list[float]] = [[0.0] * 4 for _ in range(4)]
        self.mass: list[list[float]] = [[0.0] * 4 for _ in range(4)]
        self.q: FloatArray | None = None
        """The configuration the terms were last evaluated at (the array given)."""
        self.q_list: list[float] = [0.0] * 4
        """The same configuration as 4 floats [rad] (``q.tolist()``, once per update)."""

    def update(self, q_rad: FloatArray) -> None:
        """Evaluate every term at ``q_rad``: float64 array of shape (4,) [rad], joint order.

        Four pinocchio algorithms: the generalized-gravity derivative pass (which also
        computes the joint placements, the joint Jacobians and G on its way), the frame's
        placement and Jacobian, and the CRBA. Where that pass does not leave the
        kinematics behind (see :func:`gravity_derivative_pass_fills_kinematics`), the
        joint Jacobians and G are computed by their own algorithms after it.
        """
        model, data, fid = self._model, self._data, self._fid
        self.q = q_rad
        self.q_list = q_rad.tolist()
        self.dg = pin.computeGeneralizedGravityDerivatives(model, data, q_rad).tolist()
        if self._one_pass:
            self.g = data.g.tolist()
        else:
            pin.computeJointJacobians(model, data, q_rad)  # oMi and data.J at q
            self.g = pin.computeGeneralizedGravity(model, data, q_rad).tolist()
        self.x = pin.updateFramePlacement(model, data, fid).translation.tolist()
        self.jac = pin.getFrameJacobian(model, data, fid, _LWA)[:3].tolist()
        mass = pin.crba(model, data, q_rad).tolist()
        if not self._full_m:  # M is symmetric; older pinocchio releases fill its upper triangle
            (m00, m01, m02, m03), (_, m11, m12, m13), (_, _, m22, m23), (_, _, _, m33) = mass
            mass = [
                [m00, m01, m02, m03],
                [m01, m11, m12, m13],
                [m02, m12, m22, m23],
                [m03, m13, m23, m33],
            ]
        self.mass = mass

    def inverse_dynamics(self, v_rad_s: FloatArray, a_rad_s2: FloatArray) -> list[float]:
        """M(q) q̈ + V(q, q̇) q̇ + G(q) at the last :meth:`update`'s q [N·m], 4 floats.

        One recursive Newton-Euler pass (``pinocchio.rnea``); M with the rotor armature, as
        :attr:`mass` (joint damping and friction not in).

        Args:
            v_rad_s: q̇, float64 array (4,) [rad/s].
            a_rad_s2: q̈, float64 array (4,) [rad/s²].
        """
        if self.q is None:
            raise ValueError("CycleTerms.inverse_dynamics needs update(q) first")
        tau: list[float] = pin.rnea(self._model, self._data, self.q, v_rad_s, a_rad_s2).tolist()
        ia = self._armature
        if ia is not None:
            a0, a1, a2, a3 = a_rad_s2.tolist()
            return [tau[0] + ia[0] * a0, tau[1] + ia[1] * a1, tau[2] + ia[2] * a2,
                    tau[3] + ia[3] * a3]  # fmt: skip
        return tau

    def coriolis(self, v_rad_s: FloatArray) -> list[float]:
        """V(q, q̇) q̇ at the last :meth:`update`'s q [N·m], 4 floats (joint damping not in)."""
        if self.q is None:
            raise ValueError("CycleTerms.coriolis needs update(q) first")
        nle = pin.nonLinearEffects(self._model, self._data, self.q, v_rad_s).tolist()
        g = self.g
        return [nle[0] - g[0], nle[1] - g[1], nle[2] - g[2], nle[3] - g[3]]


def rnea_includes_armature(model: pin.Model) -> bool:
    """Whether ``pinocchio.rnea`` adds the rotor armature ``I_a q̈`` (pinocchio 3 does).

    Probed once at a configuration inside the limits against ``crba`` (which has it) and
    ``nonLinearEffects``: rnea(q, q̇, q̈) = M(q) q̈ + nle(q, q̇).
    """
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    q = lower + 0.4 * (upper - lower)
    rng = np.random.default_rng(0)
    v = rng.uniform(-1.0, 1.0, model.nv)
    a = rng.uniform(-1.0, 1.0, model.nv)
    data = model.createData()
    mass = pin.crba(model, data, q).copy()
    mass = np.triu(mass) + np.triu(mass, 1).T
    expected = mass @ a + pin.nonLinearEffects(model, data, q, v)
    tau = pin.rnea(model, data, q, v, a)
    return bool(np.allclose(tau, expected, rtol=1e-9, atol=1e-12))


def gravity_derivative_pass_fills_kinematics(model: pin.Model) -> bool:
    """Whether ``computeGeneralizedGravityDerivatives`` leaves oMi, J and G in its Data.

    Its forward pass computes the joint placements and the world-frame joint Jacobian
    columns, its backward pass G (pinocchio's rnea-derivatives algorithm), but that is
    how it works, not what it promises. Probed once against the dedicated algorithms at
    a few configurations; if it ever differs, :class:`CycleTerms` runs those too.
    """
    fid = model.getFrameId(END_EFFECTOR_FRAME)
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    for frac in (0.2, 0.55, 0.9):
        q = lower + frac * (upper - lower)
        probe = model.createData()
        pin.computeGeneralizedGravityDerivatives(model, probe, q)
        placement = pin.updateFramePlacement(model, probe, fid).translation.copy()
        jac = pin.getFrameJacobian(model, probe, fid, _LWA).copy()
        gravity = probe.g.copy()
        ref = model.createData()
        pin.computeJointJacobians(model, ref, q)
        ok = (
            np.allclose(
                placement, pin.updateFramePlacement(model, ref, fid).translation, atol=1e-12
            )
            and np.allclose(jac, pin.getFrameJacobian(model, ref, fid, _LWA), atol=1e-12)
            and np.allclose(gravity, pin.computeGeneralizedGravity(model, ref, q), atol=1e-12)
        )
        if not ok:
            return False
    return True
