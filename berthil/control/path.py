"""Will a reference path keep the arm inside its joint limits? Checked before a run.

The hand's path fixes only 3 of the 4 joints; the fourth (the self-motion) is set by the
posture torque. At rest its null-space balance is Nᵀ ∇Φ = 0
(:func:`~berthil.control.posture.posture_potential_gradient`), so the posture the
controller settles in, for a hand position X, is a local minimum of Φ over the
self-motion {q : X(q) = X}. :func:`posture_ik` finds it by continuation from the
previous sample: a damped least-squares step for the hand, a Newton step on Φ along the
null-space direction of J. Along a slow path (the Fig. 4 circle takes 5 s a turn) the
controller's posture stays close to it.

:func:`check_path` samples the trajectory from the start pose over one repetition of
the path and refuses it with :class:`PathLimitError`, naming the joint and the time,
when a joint comes closer than the margin to a limit; :func:`check_experiment` does so
for a whole config (the start pose is the emulator's initial pose unless given).

Scripted forces (the emulator's pushes and pulls) move the hand off X_r: the controller
tracks X_d, which the reference model (8) makes yield along the force. With a force
script, :class:`CompliantPath` is the path checked: X_r plus eq. (8)'s response to the
script, over the whole run: :func:`check_pushes` says whether a push would take a joint
to its limit (e.g. 1.6 N against K_s,y = 20 N/m: 8 cm where the workspace around the
Fig. 4 centre leaves 3-4 cm along y and z), a warning before the run (``berthil run``,
``berthil config check``), since the prediction is approximate and the run's own
joint-limit check decides.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from berthil.config.schema import BerthilConfig, ControllerConfig
from berthil.control.posture import PostureParams, posture_potential_gradient
from berthil.control.reference_model import ReferenceModel
from berthil.control.trajectory import Sample, Trajectory, trajectory_from_config
from berthil.errors import BerthilError
from berthil.model import ArmModel

FloatArray = npt.NDArray[np.float64]

_DAMPING_M = 1e-3  # damped least squares λ [m]
_NEWTON_STEP_LIMIT_RAD = 0.05  # largest self-motion step per iteration
_CURVATURE_H_RAD = 1e-4  # finite-difference step for ∂²Φ along the null direction


class PathCheckError(BerthilError):
    """A reference path cannot be run safely (see the subclasses)."""


class PathLimitError(PathCheckError):
    """Along the path a joint comes closer to a limit than the required margin.

    Attributes:
        joint_name: the joint concerned.
        time_s: when, from the controller's start [s].
        q_rad: the predicted joint angles then [rad], (4,).
        margin_rad: how far inside its limits the joint still is [rad] (negative: beyond).
        required_margin_rad: the margin asked for [rad].
        position_in_base_m: the hand's demanded position then [m], (3,): X_r, or X_d
            for a :class:`CompliantPath`.
    """

    def __init__(
        self,
        joint_name: str,
        time_s: float,
        q_rad: FloatArray,
        margin_rad: float,
        required_margin_rad: float,
        position_in_base_m: FloatArray,
        limit_rad: float,
        path_label: str = "X_r",
    ) -> None:
        self.joint_name = joint_name
        self.time_s = time_s
        self.q_rad = np.array(q_rad)
        self.margin_rad = margin_rad
        self.required_margin_rad = required_margin_rad
        self.position_in_base_m = np.array(position_in_base_m)
        x = ", ".join(f"{v:.4f}" for v in self.position_in_base_m)
        super().__init__(
            f"path leaves the joint-limit margin: {joint_name} at t = {time_s:.2f} s is"
            f" {math.degrees(margin_rad):.2f}° from its limit {math.degrees(limit_rad):.1f}°"
            f" (needs >= {math.degrees(required_margin_rad):.2f}°), hand at {path_label} = [{x}] m"
        )


class PathUnreachableError(PathCheckError):
    """The hand cannot reach the path at some time (outside the workspace or singular).

    Attributes:
        time_s: when [s]; position_in_base_m: X_r then [m]; residual_m: distance left [m].
    """

    def __init__(
        self,
        time_s: float,
        position_in_base_m: FloatArray,
        residual_m: float,
        path_label: str = "X_r",
    ) -> None:
        self.time_s = time_s
        self.position_in_base_m = np.array(position_in_base_m)
        self.residual_m = residual_m
        x = ", ".join(f"{v:.4f}" for v in self.position_in_base_m)
        super().__init__(
            f"path unreachable at t = {time_s:.2f} s: the inverse kinematics from the previous"
            f" sample ends {residual_m * 1e3:.1f} mm short of {path_label} = [{x}] m"
        )


@dataclass(frozen=True, slots=True)
class PathReport:
    """The predicted joint motion along a path that passed the check.

    Attributes:
        times_s: sample times (n,) [s].
        q_rad: predicted joint angles (n, 4) [rad].
        margin_rad: per joint, the smallest distance to either limit over the path (4,).
        worst_time_s: per joint, when that smallest distance occurs (4,) [s].
    """

    times_s: FloatArray
    q_rad: FloatArray
    margin_rad: FloatArray
    worst_time_s: FloatArray


def _null_direction(jac: FloatArray) -> FloatArray:
    """Unit vector spanning the null space of a rank-3 J (3, 4): signed 3×3 minors."""
    n = np.array([(-1.0) ** j * np.linalg.det(np.delete(jac, j, axis=1)) for j in range(4)])
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 0.0 else n


def _gradient(model: ArmModel, q: FloatArray, posture: PostureParams) -> FloatArray:
    return posture_potential_gradient(q, model.gravity(q), model.gravity_derivative(q), posture)


def _curvature_along_self_motion(
    model: ArmModel, q: FloatArray, n: FloatArray, slope: float, posture: PostureParams
) -> float:
    """d²Φ/ds² along the self-motion through q (hand fixed), by a finite difference.

    The self-motion is curved: a step h along the null direction n moves the hand by
    O(h²), so the step is pulled back onto the hand's position (one Gauss-Newton step)
    before Φ's slope is read again. (nᵀ ∇²Φ n alone misses the curvature term, which
    matters because ∇Φ has a large component across the self-motion.)
    """
    h = _CURVATURE_H_RAD
    x = model.position_ee_in_base(q)
    q_h = q + h * n
    jac_h = model.jacobian_position(q_h)
    q_h = q_h + jac_h.T @ np.linalg.solve(jac_h @ jac_h.T, x - model.position_ee_in_base(q_h))
    n_h = _null_direction(model.jacobian_position(q_h))
    if float(n_h @ n) < 0.0:
        n_h = -n_h
    return (float(n_h @ _gradient(model, q_h, posture)) - slope) / h


def posture_ik(
    model: ArmModel,
    target_in_base_m: npt.ArrayLike,
    q_init_rad: npt.ArrayLike,
    posture: PostureParams,
    *,
    tol_m: float = 1e-7,
    max_iterations: int = 100,
) -> tuple[FloatArray, float]:
    """The posture the controller settles in with the hand at a target, near ``q_init``.

    Args:
        model: the arm model.
        target_in_base_m: hand position X [m], (3,).
        q_init_rad: where to start (the previous sample's answer) [rad], (4,).
        posture: the posture torque's parameters (defines Φ).
        tol_m: hand position tolerance [m].
        max_iterations: iteration limit.

    Returns:
        (q [rad] (4,), remaining hand position error [m]). Joint limits are not imposed:
        the caller checks them.
    """
    target = np.asarray(target_in_base_m, dtype=np.float64)
    q = np.array(q_init_rad, dtype=np.float64)
    residual = math.inf
    for _ in range(max_iterations):
        err = target - model.position_ee_in_base(q)
        residual = float(np.linalg.norm(err))
        jac = model.jacobian_position(q)
        dq = jac.T @ np.linalg.solve(jac @ jac.T + _DAMPING_M**2 * np.eye(3), err)
        n = _null_direction(jac)
        slope = float(n @ _gradient(model, q, posture))
        curvature = _curvature_along_self_motion(model, q, n, slope, posture)
        if curvature > 1e-9:
            ds = -slope / curvature
        else:  # not convex here: a bounded step downhill
            ds = -math.copysign(_NEWTON_STEP_LIMIT_RAD, slope)
        ds = max(-_NEWTON_STEP_LIMIT_RAD, min(_NEWTON_STEP_LIMIT_RAD, ds))
        q = q + dq + ds * n
        if residual < tol_m and abs(ds) < 1e-9:
            break
    residual = float(np.linalg.norm(target - model.position_ee_in_base(q)))
    return q, residual


ForceScript = Callable[[float], Sequence[float]]
"""Force on the hand at a time [s] → 3 floats [N], base frame (e.g. the emulator's
:meth:`~berthil.emulator.world.World.scripted_force_on_hand_n`)."""


class CompliantPath:
    """X_d predicted from a reference path and a force script: X_r + eq. (8)'s response.

    The reference model (8) is run at its own period over ``horizon_s`` with F_ext =
    −(force on the hand) from the script (the paper's sign), as the controller runs it
    with an ideal force estimate; :meth:`sample` returns X_r(t) + ε(t) (Ẋ_r, Ẍ_r as the
    trajectory's). A :class:`Trajectory` for :func:`check_path`.

    Args:
        trajectory: the reference path X_r.
        reference: the reference model (``controller.reference`` at the control period);
            it is reset and run here.
        force_on_hand_n: the script.
        horizon_s: how long the run lasts [s]; at least the trajectory's horizon is
            checked.
    """

    label = "X_d (X_r + the eq. (8) response to the scripted forces)"

    def __init__(
        self,
        trajectory: Trajectory,
        reference: ReferenceModel,
        force_on_hand_n: ForceScript,
        horizon_s: float,
    ) -> None:
        if not horizon_s >= 0.0:
            raise ValueError(f"horizon_s must be >= 0, got {horizon_s}")
        self.trajectory = trajectory
        self._horizon_s = max(float(horizon_s), trajectory.check_horizon_s)
        self._period_s = reference.period_s
        steps = math.ceil(self._horizon_s / self._period_s) + 1
        deviation = np.empty((steps, 3))
        zero = [0.0, 0.0, 0.0]
        reference.reset()
        for k in range(steps):
            f = force_on_hand_n(k * self._period_s)
            x_d, _, _ = reference.advance(zero, zero, zero, [-f[0], -f[1], -f[2]])
            deviation[k] = x_d
        reference.reset()
        if not deviation.any():  # no force in the run: the trajectory's own horizon will do
            self._horizon_s = trajectory.check_horizon_s
            deviation = deviation[: math.ceil(self._horizon_s / self._period_s) + 1]
        self.deviation_m = deviation
        """ε = X_d − X_r at each period from t = 0, (steps, 3) [m]."""

    @property
    def check_horizon_s(self) -> float:
        return self._horizon_s

    def sample(self, t_s: float) -> Sample:
        x_r, xd_r, xdd_r = self.trajectory.sample(t_s)
        k = min(max(round(t_s / self._period_s), 0), len(self.deviation_m) - 1)
        e0, e1, e2 = self.deviation_m[k].tolist()
        return [x_r[0] + e0, x_r[1] + e1, x_r[2] + e2], xd_r, xdd_r


def check_path(
    model: ArmModel,
    trajectory: Trajectory,
    q_start_rad: npt.ArrayLike,
    posture: PostureParams,
    margin_rad: float,
    step_s: float,
    *,
    reach_tol_m: float = 1e-5,
) -> PathReport:
    """Predict the joints along the trajectory and refuse it if it leaves the margin.

    Samples t = 0, step_s, ... up to ``trajectory.check_horizon_s`` (one repetition),
    starting from the start pose.

    Raises:
        PathLimitError: a joint comes within ``margin_rad`` of a limit (the first time
            and joint it happens).
        PathUnreachableError: the hand cannot reach X_r at some sample.
    """
    if not step_s > 0.0:
        raise ValueError(f"step_s must be > 0, got {step_s}")
    lower, upper = model.lower_limits_rad, model.upper_limits_rad
    names = model.joint_names
    label = getattr(trajectory, "label", "X_r")
    horizon = trajectory.check_horizon_s
    times = np.arange(0.0, horizon + 0.5 * step_s, step_s)
    q = np.array(q_start_rad, dtype=np.float64)
    qs = np.empty((len(times), 4))
    margin = np.full(4, np.inf)
    worst_t = np.zeros(4)
    for k, t in enumerate(times):
        x_r = np.array(trajectory.sample(float(t))[0])
        q, residual = posture_ik(model, x_r, q, posture, max_iterations=200 if k == 0 else 50)
        if residual > reach_tol_m:
            raise PathUnreachableError(float(t), x_r, residual, label)
        qs[k] = q
        to_lower, to_upper = q - lower, upper - q
        here = np.minimum(to_lower, to_upper)
        for j in range(4):
            if here[j] < margin[j]:
                margin[j], worst_t[j] = here[j], t
            if here[j] < margin_rad:
                limit = lower[j] if to_lower[j] < to_upper[j] else upper[j]
                raise PathLimitError(
                    names[j],
                    float(t),
                    q,
                    float(here[j]),
                    margin_rad,
                    x_r,
                    limit,
                    label,
                )
    return PathReport(times_s=times, q_rad=qs, margin_rad=margin, worst_time_s=worst_t)


def check_pushes(
    model: ArmModel,
    trajectory: Trajectory,
    q_start_rad: npt.ArrayLike,
    config: ControllerConfig,
    period_s: float,
    force_on_hand_n: ForceScript,
    duration_s: float,
) -> PathCheckError | None:
    """Would the scripted pushes take a joint to its limit? A prediction, not a verdict.

    X_d (:class:`CompliantPath` over ``duration_s``) is followed with the posture the
    controller settles in; the answer is the first joint it takes to (or past) its limit,
    or a hand more than 1 mm out of reach, as the error :func:`check_path` would raise.
    Such a push is likely to end the run in the safety layer's joint-limit stop, or to
    leave the hand short of X_d (the compliance then stiffens). The prediction assumes an
    ideal F_ext (the estimate's dead zone yields a little less) and has been seen 0.6° off
    near the abduction limit, so it warns rather than refuses: the run's own joint-limit
    check has the last word.

    Args:
        model: the arm model.
        trajectory: X_r from the start.
        q_start_rad: the start pose [rad], (4,).
        config: the ``controller`` section (trajectory, posture, reference).
        period_s: the control period [s] (the reference model's).
        force_on_hand_n: the emulated world's scripted pushes.
        duration_s: how long the run lasts [s].

    Returns:
        None when X_d stays inside the limits (or there is no force), else the error.
    """
    compliant = CompliantPath(
        trajectory,
        ReferenceModel.from_config(config.reference, period_s),
        force_on_hand_n,
        duration_s,
    )
    if not compliant.deviation_m.any():
        return None
    posture = PostureParams.from_config(
        config.posture, model.lower_limits_rad, model.upper_limits_rad
    )
    step_s = config.trajectory.path_check_step_s
    try:
        check_path(model, compliant, q_start_rad, posture, 0.0, step_s, reach_tol_m=1e-3)
    except PathCheckError as exc:
        return exc
    return None


def check_experiment_pushes(
    config: BerthilConfig,
    model: ArmModel,
    force_on_hand_n: ForceScript,
    duration_s: float | None = None,
) -> PathCheckError | None:
    """:func:`check_pushes` for a whole config, from the emulator's start pose.

    Args:
        config: the loaded config.
        model: the arm model.
        force_on_hand_n: the scripted pushes (the emulated world's).
        duration_s: how long the run lasts [s]; default ``controller.duration_s``.
    """
    q_start = np.deg2rad(np.array(config.emulator.initial_position_deg, dtype=np.float64))
    trajectory = trajectory_from_config(
        config.controller.trajectory, model.position_ee_in_base(q_start).tolist()
    )
    return check_pushes(
        model,
        trajectory,
        q_start,
        config.controller,
        1.0 / config.bus.control_rate_hz,
        force_on_hand_n,
        config.controller.duration_s if duration_s is None else duration_s,
    )


def check_experiment(
    config: BerthilConfig, model: ArmModel, q_start_rad: npt.ArrayLike | None = None
) -> PathReport:
    """:func:`check_path` for a whole config: its trajectory, posture and margin.

    Args:
        config: the loaded config (``controller.trajectory``, ``controller.posture``).
        model: the arm model.
        q_start_rad: start pose [rad]; default the emulator's ``initial_position_deg``.
    """
    traj_cfg = config.controller.trajectory
    if q_start_rad is None:
        q_start = np.deg2rad(np.array(config.emulator.initial_position_deg, dtype=np.float64))
    else:
        q_start = np.asarray(q_start_rad, dtype=np.float64)
    trajectory = trajectory_from_config(traj_cfg, model.position_ee_in_base(q_start).tolist())
    posture = PostureParams.from_config(
        config.controller.posture, model.lower_limits_rad, model.upper_limits_rad
    )
    return check_path(
        model,
        trajectory,
        q_start,
        posture,
        math.radians(traj_cfg.path_margin_deg),
        traj_cfg.path_check_step_s,
    )
