"""Rigid-body model of the 4-DOF BERT II left arm: kinematics, dynamics and task-space terms.

Pure model code: pinocchio and numpy only (no MuJoCo, no bus, no I/O beyond reading
the model file once). The same MJCF file (``models/bert2_arm.xml``) is loaded by the
MuJoCo emulator, so the controller's model and the emulated plant agree by construction
(``tests/test_model.py`` checks it).

Conventions (see ``models/README.md``):

* Base frame fixed in the shoulder: x forward, y left (outward for the left arm), z up.
  Suffix ``_in_base`` means "expressed in the base frame".
* Joint order ``shoulder_flexion, shoulder_abduction, humeral_rotation, elbow_flexion``;
  ``q`` [rad] and ``v`` = q̇ [rad/s] are float arrays of shape ``(4,)``.
* The end effector is the ``end_effector`` site at the palm centre.

Paper notation (eq. (1), (2)): ``M`` joint-space inertia, ``G`` gravity vector, ``J`` the
position Jacobian of the end effector, ``A = (J M⁻¹ Jᵀ)⁻¹`` the Cartesian inertia and
``J̄ = M⁻¹ Jᵀ A`` the inertia-weighted (dynamically consistent) pseudo-inverse of ``J``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from berthil.errors import BerthilError, ModelError
from berthil.paths import ARM_MODEL_PATH

FloatArray = npt.NDArray[np.float64]

JOINT_NAMES: tuple[str, ...] = (
    "shoulder_flexion",
    "shoulder_abduction",
    "humeral_rotation",
    "elbow_flexion",
)
END_EFFECTOR_FRAME = "end_effector"

# Neutral pose of the BERT II arm as the paper gives it, joint order as JOINT_NAMES.
# The abduction value equals its upper joint limit (45°), see models/README.md.
NEUTRAL_POSE_DEG: tuple[float, ...] = (2.97, 45.0, 1.76, -43.65)

# J M⁻¹ Jᵀ is treated as singular when det <= tol · trace³. For a symmetric positive
# definite 3×3 matrix det/trace³ <= 1/27, and with two equal large eigenvalues it is about
# 1/(8 κ) for condition number κ, so the test fires for κ above roughly 1e11.
SINGULAR_DET_TOL = 1e-12

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class SingularConfigurationError(BerthilError):
    """The task-space inertia ``A = (J M⁻¹ Jᵀ)⁻¹`` does not exist at this configuration.

    The position Jacobian has lost rank (for this arm: elbow straight, where the hand
    cannot move along the shoulder-to-hand line).

    Attributes:
        q_rad: the joint configuration [rad], shape (4,).
        determinant: det(J M⁻¹ Jᵀ) [kg⁻³] that was found too small.
    """

    def __init__(self, q_rad: FloatArray, determinant: float) -> None:
        self.q_rad = np.array(q_rad, dtype=np.float64)
        self.determinant = determinant
        q_deg = ", ".join(f"{x:.4f}" for x in np.rad2deg(self.q_rad))
        super().__init__(
            f"J M⁻¹ Jᵀ is singular at q = [{q_deg}] deg (det = {determinant:.3e}): "
            "the end-effector Jacobian has lost rank, A and J̄ of eq. (2) do not exist"
        )


@dataclass(frozen=True, slots=True)
class ArmQuantities:
    """Everything the control loop needs at one state (q, v), from one call to
    :meth:`ArmModel.evaluate`. Each array is a fresh copy owned by the caller.

    Attributes:
        position_ee_in_base: X, end-effector position [m], shape (3,).
        jacobian_position: J, d X / d q in the base frame [m/rad], shape (3, 4).
        jdot_qdot: J̇ q̇, end-effector acceleration at zero joint acceleration
            [m/s²] in the base frame, shape (3,).
        mass_matrix: M, joint-space inertia including rotor armature [kg·m²],
            symmetric, shape (4, 4).
        gravity: G, generalized gravity torque [N·m], shape (4,). The torque the
            joints must apply to hold the arm still is +G.
        coriolis: V(q, q̇) q̇, Coriolis/centripetal torque [N·m], shape (4,)
            (joint damping is not included).
        cartesian_inertia: A = (J M⁻¹ Jᵀ)⁻¹ [kg], eq. (2), symmetric positive
            definite, shape (3, 3).
        dynamically_consistent_inverse: J̄ = M⁻¹ Jᵀ A, eq. (2), shape (4, 3);
            J J̄ = I₃.
    """

    position_ee_in_base: FloatArray
    jacobian_position: FloatArray
    jdot_qdot: FloatArray
    mass_matrix: FloatArray
    gravity: FloatArray
    coriolis: FloatArray
    cartesian_inertia: FloatArray
    dynamically_consistent_inverse: FloatArray


class ArmModel:
    """Kinematics and dynamics of the 4-DOF BERT II arm, computed with pinocchio.

    Build it with :meth:`from_mjcf`. The instance keeps one pinocchio ``Data`` as
    scratch space, so it is **not thread-safe**: use one ``ArmModel`` per thread.
    Every method returns new arrays (never views into pinocchio's data).
    """

    __slots__ = (
        "_data",
        "_frame_id",
        "_full_m",
        "_link_masses_kg",
        "_lower",
        "_model",
        "_neutral",
        "_source",
        "_upper",
    )

    def __init__(self, model: pin.Model, source: str = "<pinocchio model>") -> None:
        """Wrap a pinocchio model after checking its structure.

        Args:
            model: a pinocchio model of the arm (as built from ``models/bert2_arm.xml``).
            source: where the model came from, used in error messages.

        Raises:
            ModelError: the joints are not exactly :data:`JOINT_NAMES` as a serial chain
                of 1-DOF revolute joints in that order, the limits are not finite, or
                the ``end_effector`` frame is missing.
        """
        _check_structure(model, source)
        self._model = model
        self._data = model.createData()
        self._source = source
        self._frame_id: int = int(model.getFrameId(END_EFFECTOR_FRAME))
        self._lower: FloatArray = np.array(model.lowerPositionLimit, dtype=np.float64)
        self._upper: FloatArray = np.array(model.upperPositionLimit, dtype=np.float64)
        self._neutral: FloatArray = np.deg2rad(np.array(NEUTRAL_POSE_DEG, dtype=np.float64))
        self._link_masses_kg = _link_masses(model)
        self._full_m = fills_both_triangles(model)

    @classmethod
    def from_mjcf(cls, path: str | Path = ARM_MODEL_PATH) -> ArmModel:
        """Load the arm from an MJCF file with ``pinocchio.buildModelFromMJCF``.

        Args:
            path: the MJCF file; default ``models/bert2_arm.xml``.

        Raises:
            ModelError: the file is missing, cannot be parsed, or does not describe the
                expected arm (message names the file and what is wrong).
        """
        p = Path(path)
        if not p.is_file():
            raise ModelError(f"{p}: arm model file not found")
        try:
            model = pin.buildModelFromMJCF(str(p))
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"{p}: pinocchio cannot build a model from this MJCF: {exc}") from exc
        return cls(model, source=str(p))

    # ------------------------------------------------------------------ properties

    @property
    def source(self) -> str:
        """Where the model was loaded from (file path)."""
        return self._source

    @property
    def pinocchio_model(self) -> pin.Model:
        """The pinocchio model (read it, never modify it; make your own ``createData()``).

        For code that evaluates the model at its own pace with its own scratch data, such
        as :class:`berthil.model.terms.CycleTerms` (the control loop's lean evaluation).
        """
        return self._model

    @property
    def end_effector_frame_id(self) -> int:
        """pinocchio frame index of the ``end_effector`` site."""
        return self._frame_id

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names in the order of q."""
        return JOINT_NAMES

    @property
    def nq(self) -> int:
        """Number of joints (4)."""
        return len(JOINT_NAMES)

    @property
    def lower_limits_rad(self) -> FloatArray:
        """Lower joint limits [rad], shape (4,)."""
        return np.array(self._lower, dtype=np.float64)

    @property
    def upper_limits_rad(self) -> FloatArray:
        """Upper joint limits [rad], shape (4,)."""
        return np.array(self._upper, dtype=np.float64)

    @property
    def link_masses_kg(self) -> dict[str, float]:
        """Mass [kg] of every body of the MJCF (world excluded), by body name."""
        return dict(self._link_masses_kg)

    @property
    def total_mass_kg(self) -> float:
        """Mass [kg] of the whole arm."""
        return float(sum(self._link_masses_kg.values()))

    @property
    def robot_name(self) -> str:
        """The robot's name: the MJCF ``<mujoco model=...>`` attribute (``bert2_left_arm``)."""
        return str(self._model.name)

    @property
    def gravity_in_base_m_per_s2(self) -> FloatArray:
        """Gravitational acceleration in the base frame [m/s²], shape (3,): (0, 0, −9.81)."""
        return np.array(self._model.gravity.linear, dtype=np.float64)

    @property
    def inertial_parameters(self) -> FloatArray:
        """Inertial parameters of the four moving bodies, shape (40,), in the order of
        :meth:`gravity_regressor`'s columns: per joint body (joint order) pinocchio's
        ``[m, m·c_x, m·c_y, m·c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` [kg, kg·m, kg·m²],
        the first moment ``m·c`` and the inertia about the joint frame, in that frame.
        Fixed bodies without a joint (the hand) are merged into their parent body."""
        return np.concatenate(
            [
                np.asarray(self._model.inertias[i].toDynamicParameters(), dtype=np.float64)
                for i in range(1, self.nq + 1)
            ]
        )

    @property
    def neutral_pose_rad(self) -> FloatArray:
        """Published neutral pose [rad], shape (4,): flex 2.97°, abduction 45°,
        humeral 1.76°, elbow −43.65°. The abduction equals its upper limit."""
        return np.array(self._neutral, dtype=np.float64)

    # ------------------------------------------------------------------ kinematics

    def position_ee_in_base(self, q: npt.ArrayLike) -> FloatArray:
        """X: end-effector (palm centre) position in the base frame [m], shape (3,).

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = self._vector(q, "q")
        pin.forwardKinematics(self._model, self._data, qa)
        pin.updateFramePlacement(self._model, self._data, self._frame_id)
        return np.array(self._data.oMf[self._frame_id].translation, dtype=np.float64)

    def jacobian_position(self, q: npt.ArrayLike) -> FloatArray:
        """J: position Jacobian of the end effector, X' = J q', in the base frame
        (pinocchio LOCAL_WORLD_ALIGNED, linear rows) [m/rad], shape (3, 4).

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = self._vector(q, "q")
        j6 = pin.computeFrameJacobian(self._model, self._data, qa, self._frame_id, _LWA)
        return np.array(j6[:3], dtype=np.float64)

    def jdot_qdot(self, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """J̇ q̇: classical acceleration of the end effector in the base frame at zero
        joint acceleration [m/s²], shape (3,). Then Ẍ = J q̈ + J̇ q̇.

        Args:
            q: joint angles [rad], shape (4,).
            v: joint velocities [rad/s], shape (4,).
        """
        qa = self._vector(q, "q")
        va = self._vector(v, "v")
        pin.forwardKinematics(self._model, self._data, qa, va, np.zeros(self.nq))
        acc = pin.getFrameClassicalAcceleration(self._model, self._data, self._frame_id, _LWA)
        return np.array(acc.linear, dtype=np.float64)

    # ------------------------------------------------------------------ dynamics

    def mass_matrix(self, q: npt.ArrayLike) -> FloatArray:
        """M: joint-space inertia matrix [kg·m²], symmetric, shape (4, 4).

        Includes the rotor armature of the MJCF joints (``armature``), so it equals
        MuJoCo's ``mj_fullM`` for the same file.

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = self._vector(q, "q")
        pin.crba(self._model, self._data, qa)
        return self._mass_from_data()

    def gravity(self, q: npt.ArrayLike) -> FloatArray:
        """G: generalized gravity vector [N·m], shape (4,) (eq. (1)).

        Sign: the joint torques that hold the arm still are T = +G.

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = self._vector(q, "q")
        return np.array(
            pin.computeGeneralizedGravity(self._model, self._data, qa), dtype=np.float64
        )

    def gravity_regressor(self, q: npt.ArrayLike) -> FloatArray:
        """Y(q): joint torque regressor at zero velocity and acceleration, shape (4, 40),
        so that ``G(q) = Y(q) @ inertial_parameters`` (pinocchio's
        ``computeJointTorqueRegressor`` with q̇ = q̈ = 0). Only the masses and first
        moments (columns 0..3 of each body's block of 10) have non-zero columns.

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = self._vector(q, "q")
        zero = np.zeros(self.nq)
        y = pin.computeJointTorqueRegressor(self._model, self._data, qa, zero, zero)
        return np.array(y, dtype=np.float64)

    def gravity_derivative(self, q: npt.ArrayLike) -> FloatArray:
        """∂G/∂q [N·m/rad], shape (4, 4); entry (i, j) is ∂G_i/∂q_j.

        Args:
            q: joint angles [rad], shape (4,).
        """
        qa = self._vector(q, "q")
        dg = pin.computeGeneralizedGravityDerivatives(self._model, self._data, qa)
        return np.array(dg, dtype=np.float64)

    def coriolis(self, q: npt.ArrayLike, v: npt.ArrayLike) -> FloatArray:
        """V(q, q̇) q̇: Coriolis and centripetal torque [N·m], shape (4,).

        Joint damping is not included (it is a property of the drives).

        Args:
            q: joint angles [rad], shape (4,).
            v: joint velocities [rad/s], shape (4,).
        """
        qa = self._vector(q, "q")
        va = self._vector(v, "v")
        nle: FloatArray = np.array(
            pin.nonLinearEffects(self._model, self._data, qa, va), dtype=np.float64
        )
        grav: FloatArray = np.array(
            pin.computeGeneralizedGravity(self._model, self._data, qa), dtype=np.float64
        )
        return nle - grav

    # ------------------------------------------------------------------ task space

    def cartesian_inertia(self, q: npt.ArrayLike) -> FloatArray:
        """A = (J M⁻¹ Jᵀ)⁻¹: Cartesian (task-space) inertia [kg], eq. (2), shape (3, 3).

        Args:
            q: joint angles [rad], shape (4,).

        Raises:
            SingularConfigurationError: J has lost rank (elbow straight).
        """
        a, _ = self._task_space_at(self._vector(q, "q"))
        return a

    def dynamically_consistent_inverse(self, q: npt.ArrayLike) -> FloatArray:
        """J̄ = M⁻¹ Jᵀ A: inertia-weighted pseudo-inverse of J, eq. (2), shape (4, 3).

        Args:
            q: joint angles [rad], shape (4,).

        Raises:
            SingularConfigurationError: J has lost rank (elbow straight).
        """
        _, jbar = self._task_space_at(self._vector(q, "q"))
        return jbar

    def evaluate(self, q: npt.ArrayLike, v: npt.ArrayLike) -> ArmQuantities:
        """All model terms of the control loop at (q, v) from one pinocchio pass.

        One ``computeAllTerms`` (forward kinematics with velocities, joint Jacobians,
        CRBA, non-linear effects, gravity), then M⁻¹ from pinocchio's sparse Cholesky
        of that M and a closed-form 3×3 inverse for A, no ``numpy.linalg`` call.

        Args:
            q: joint angles [rad], shape (4,).
            v: joint velocities [rad/s], shape (4,).

        Raises:
            SingularConfigurationError: J has lost rank (elbow straight).
        """
        qa = self._vector(q, "q")
        va = self._vector(v, "v")
        model, data, fid = self._model, self._data, self._frame_id
        # Computes data.oMi, data.v, data.a (with q̈ = 0), data.J, data.M, data.nle, data.g.
        pin.computeAllTerms(model, data, qa, va)
        pin.updateFramePlacement(model, data, fid)
        x = np.array(data.oMf[fid].translation, dtype=np.float64)
        jac = np.array(pin.getFrameJacobian(model, data, fid, _LWA)[:3], dtype=np.float64)
        acc = pin.getFrameClassicalAcceleration(model, data, fid, _LWA)
        jdqd = np.array(acc.linear, dtype=np.float64)
        mass = self._mass_from_data()
        grav = np.array(data.g, dtype=np.float64)
        cor = np.array(data.nle, dtype=np.float64) - grav
        a, jbar = self._task_space(jac, self._minv_from_data(), qa)
        return ArmQuantities(
            position_ee_in_base=x,
            jacobian_position=jac,
            jdot_qdot=jdqd,
            mass_matrix=mass,
            gravity=grav,
            coriolis=cor,
            cartesian_inertia=a,
            dynamically_consistent_inverse=jbar,
        )

    # ------------------------------------------------------------------ internals

    def _vector(self, x: npt.ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape != (4,):
            raise ValueError(
                f"{name} must have shape (4,) [joint order {JOINT_NAMES}], got {arr.shape}"
            )
        return arr

    def _mass_from_data(self) -> FloatArray:
        """Symmetric copy of the M currently in ``self._data``."""
        if self._full_m:
            return np.array(self._data.M, dtype=np.float64)
        return _symmetric_from_upper(self._data.M)

    def _minv_from_data(self) -> FloatArray:
        """M⁻¹ from the M currently in ``self._data`` (pinocchio's sparse Cholesky)."""
        pin.cholesky.decompose(self._model, self._data)
        return np.array(pin.cholesky.computeMinv(self._model, self._data), dtype=np.float64)

    def _task_space_at(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        model, data, fid = self._model, self._data, self._frame_id
        pin.computeJointJacobians(model, data, q)  # also runs forward kinematics
        jac = np.array(pin.getFrameJacobian(model, data, fid, _LWA)[:3], dtype=np.float64)
        pin.crba(model, data, q)
        return self._task_space(jac, self._minv_from_data(), q)

    @staticmethod
    def _task_space(
        jac: FloatArray, minv: FloatArray, q: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """A and J̄ of eq. (2) from J (3, 4) and M⁻¹ (4, 4)."""
        minv_jt = minv @ jac.T  # M⁻¹ Jᵀ, (4, 3)
        lam_inv = jac @ minv_jt  # J M⁻¹ Jᵀ, (3, 3)
        a = _inverse_spd3(lam_inv, q)  # eq. (2): A = (J M⁻¹ Jᵀ)⁻¹
        jbar = minv_jt @ a  # eq. (2): J̄ = M⁻¹ Jᵀ A
        return a, jbar


def _inverse_spd3(s: FloatArray, q: FloatArray) -> FloatArray:
    """Inverse of a symmetric positive definite 3×3 matrix by cofactors.

    Uses the upper triangle only, so the result is exactly symmetric. A few µs, against
    ~20-30 µs for ``numpy.linalg.inv`` on a matrix this small.
    """
    (a, b, c), (_, d, e), (_, _, f) = s.tolist()
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    det = a * c00 + b * c01 + c * c02
    trace = a + d + f
    if not det > SINGULAR_DET_TOL * trace * trace * trace:  # also catches NaN
        raise SingularConfigurationError(q, det)
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    k = 1.0 / det
    c00, c01, c02, c11, c12, c22 = k * c00, k * c01, k * c02, k * c11, k * c12, k * c22
    return np.array((c00, c01, c02, c01, c11, c12, c02, c12, c22)).reshape(3, 3)


_UPPER_4 = np.triu_indices(4, 1)


def _symmetric_from_upper(m: FloatArray) -> FloatArray:
    """Copy of a 4×4 matrix with its lower triangle mirrored from the upper one."""
    out = np.array(m, dtype=np.float64)
    out[_UPPER_4[1], _UPPER_4[0]] = out[_UPPER_4]
    return out


def fills_both_triangles(model: pin.Model) -> bool:
    """Whether this pinocchio's CRBA and computeAllTerms write the whole of data.M.

    Older pinocchio releases only guarantee the upper triangle; pinocchio 4.1 fills both.
    Probed once on a scratch Data at two configurations, so the hot path can skip the
    mirroring (~4 µs) when it is not needed.
    """
    data = model.createData()
    lower, upper = model.lowerPositionLimit, model.upperPositionLimit
    for frac in (0.3, 0.8):
        q = lower + frac * (upper - lower)
        data.M[:, :] = 0.0
        pin.crba(model, data, q)
        if not np.array_equal(data.M, data.M.T):
            return False
        data.M[:, :] = 0.0
        pin.computeAllTerms(model, data, q, np.zeros(model.nv))
        if not np.array_equal(data.M, data.M.T):
            return False
    return True


def _check_structure(model: pin.Model, source: str) -> None:
    names = tuple(model.names)[1:]
    if names != JOINT_NAMES:
        raise ModelError(
            f"{source}: expected exactly the joints {list(JOINT_NAMES)} in this order, "
            f"found {list(names)}"
        )
    if model.nq != len(JOINT_NAMES) or model.nv != len(JOINT_NAMES):
        raise ModelError(f"{source}: expected nq = nv = 4, found nq = {model.nq}, nv = {model.nv}")
    for i, name in enumerate(JOINT_NAMES, start=1):
        joint = model.joints[i]
        kind = joint.shortname()
        if joint.nq != 1 or joint.nv != 1 or not kind.startswith("JointModelR"):
            raise ModelError(
                f"{source}: joint {name!r} must be a 1-DOF hinge, found {kind} "
                f"(nq = {joint.nq}, nv = {joint.nv})"
            )
        if model.parents[i] != i - 1:
            parent = model.names[model.parents[i]]
            raise ModelError(
                f"{source}: joint {name!r} must be a child of {model.names[i - 1]!r} "
                f"(serial chain), found parent {parent!r}"
            )
    lower = np.asarray(model.lowerPositionLimit)
    upper = np.asarray(model.upperPositionLimit)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper)) and np.all(lower < upper)):
        raise ModelError(
            f"{source}: every joint needs a finite range lower < upper, found "
            f"lower = {lower.tolist()} rad, upper = {upper.tolist()} rad"
        )
    if not model.existFrame(END_EFFECTOR_FRAME):
        raise ModelError(f"{source}: no frame (MJCF site) named {END_EFFECTOR_FRAME!r}")


def _link_masses(model: pin.Model) -> dict[str, float]:
    """Mass of each MJCF body.

    pinocchio's MJCF parser merges a body without joint (the hand) into the inertia of
    its parent joint, and keeps the body's own inertia on a FIXED_JOINT frame
    (``hand_fixed``). So: a fixed body's mass is that frame's inertia; a moving body's
    mass is its joint inertia minus the fixed bodies merged into it.
    """
    frames = model.frames
    fixed_mass: dict[int, float] = {}  # BODY frame index -> mass, bodies without joint
    merged: dict[int, float] = {}  # joint index -> mass of fixed bodies merged into it
    for index, frame in enumerate(frames):
        previous = frames[frame.parentFrame]
        if frame.type == pin.FrameType.BODY and previous.type == pin.FrameType.FIXED_JOINT:
            fixed_mass[index] = float(previous.inertia.mass)
            merged[frame.parentJoint] = merged.get(frame.parentJoint, 0.0) + fixed_mass[index]
    masses: dict[str, float] = {}
    for index, frame in enumerate(frames):
        if index in fixed_mass:
            masses[frame.name] = fixed_mass[index]
        elif frame.type == pin.FrameType.BODY:
            joint = frame.parentJoint
            masses[frame.name] = float(model.inertias[joint].mass) - merged.get(joint, 0.0)
    return masses
