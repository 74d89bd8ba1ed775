"""The posture torque T_p of eq. (9): effort minimisation in the null space of the task.

The paper controls the redundant degree of freedom "by minimizing the joint effort
function U_p = Gᵀ K_m⁻¹ G" (section II, after [20], [21]); K_m is the diagonal actuator
activation matrix. Here K_m [N·m] is each joint's torque capacity, so U_p [N·m] weighs
each joint's gravity load by how much of its drive it uses. The posture torque is

    T_p = [G] − g_U ∇U_p − k_lim ∇B(q) − D q̇,    ∇U_p = 2 (∂G/∂q)ᵀ K_m⁻¹ G,

and eq. (9) applies it through Nᵀ = I − Jᵀ J̄ᵀ, so it cannot move the hand:

* ``−g_U ∇U_p`` (``effort_gain_rad``): the paper's effort minimisation;
* ``[G]`` (``null_space_gravity``): the model's gravity, of which Nᵀ keeps only the
  null-space part (the task part is the law's feed-forward, or f̂'s, eq. (4)). Without
  it the null-space motion is driven by gravity and settles near the potential-energy
  minimum of the self-motion instead of the effort minimum;
* ``−k_lim ∇B`` with B = ½ Σ max(0, band − distance to a limit)²: a spring that only
  acts within ``limit_band_deg`` of a joint limit. An addition to the paper: on this
  arm the effort minimum of the self-motion lies at the humeral-rotation and flexion
  limits for much of the workspace, and the neutral pose sits on the abduction limit;
* ``−D q̇`` (``damping_n_m_s_per_rad``): null-space damping, so the redundant motion
  settles.

At rest the null-space part of the torque balance is Nᵀ(T_p − G) = 0, so the arm's
posture settles on a stationary point of Φ = g_U U_p + k_lim B (+ the potential energy
when ``null_space_gravity`` is off) over the self-motion at the hand's position:
:func:`posture_potential_gradient` is ∇Φ, which the path check's inverse kinematics
minimises to predict the controller's posture.

The fast control step (:mod:`berthil.control.law`) computes the same terms on Python
floats; these numpy functions are the readable form, used by the path check and by the
reference implementation the tests compare the fast step with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from berthil.config.schema import PostureConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PostureParams:
    """The posture torque's parameters with the model's joint limits, joint order.

    Attributes:
        enabled: False: T_p = 0 (the paper's law without a posture controller).
        effort_gain_rad: g_U [rad]: T_p [N·m] = −g_U ∇U_p [N·m/rad].
        activation_n_m: K_m diagonal [N·m], 4 values > 0.
        damping_n_m_s_per_rad: D [N·m·s/rad].
        null_space_gravity: add the model's G (its null-space part survives Nᵀ).
        limit_band_rad: width of the band inside each limit where the spring acts [rad].
        limit_stiffness_n_m_per_rad: k_lim [N·m/rad].
        lower_rad, upper_rad: joint limits [rad], 4 values each.
    """

    enabled: bool
    effort_gain_rad: float
    activation_n_m: tuple[float, ...]
    damping_n_m_s_per_rad: float
    null_space_gravity: bool
    limit_band_rad: float
    limit_stiffness_n_m_per_rad: float
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]

    @classmethod
    def from_config(
        cls, config: PostureConfig, lower_rad: npt.ArrayLike, upper_rad: npt.ArrayLike
    ) -> PostureParams:
        """From ``controller.posture`` and the model's joint limits."""
        return cls(
            enabled=config.enabled,
            effort_gain_rad=config.effort_gain_rad,
            activation_n_m=tuple(float(x) for x in config.activation_n_m),
            damping_n_m_s_per_rad=config.damping_n_m_s_per_rad,
            null_space_gravity=config.null_space_gravity,
            limit_band_rad=math.radians(config.limit_band_deg),
            limit_stiffness_n_m_per_rad=config.limit_stiffness_n_m_per_rad,
            lower_rad=tuple(float(x) for x in np.asarray(lower_rad, dtype=np.float64)),
            upper_rad=tuple(float(x) for x in np.asarray(upper_rad, dtype=np.float64)),
        )


def effort(gravity_n_m: npt.ArrayLike, activation_n_m: Sequence[float]) -> float:
    """U_p = Gᵀ K_m⁻¹ G [N·m] (section II), G (4,) [N·m], K_m diagonal (4,) [N·m]."""
    g = np.asarray(gravity_n_m, dtype=np.float64)
    return float(g @ (g / np.asarray(activation_n_m, dtype=np.float64)))


def effort_gradient(
    gravity_n_m: npt.ArrayLike, gravity_derivative: npt.ArrayLike, activation_n_m: Sequence[float]
) -> FloatArray:
    """∇U_p = 2 (∂G/∂q)ᵀ K_m⁻¹ G [N·m/rad], shape (4,); ∂G/∂q (4, 4), entry (i, j) ∂G_i/∂q_j."""
    g = np.asarray(gravity_n_m, dtype=np.float64)
    dg = np.asarray(gravity_derivative, dtype=np.float64)
    out: FloatArray = 2.0 * dg.T @ (g / np.asarray(activation_n_m, dtype=np.float64))
    return out


def limit_spring_gradient(q_rad: npt.ArrayLike, params: PostureParams) -> FloatArray:
    """∇B [rad], B = ½ Σ_i (max(0, q_i − (upper_i − band))² + max(0, lower_i + band − q_i)²)."""
    q = np.asarray(q_rad, dtype=np.float64)
    band = params.limit_band_rad
    upper = np.asarray(params.upper_rad) - band
    lower = np.asarray(params.lower_rad) + band
    out: FloatArray = np.maximum(0.0, q - upper) - np.maximum(0.0, lower - q)
    return out


def posture_torque(
    q_rad: npt.ArrayLike,
    v_rad_per_s: npt.ArrayLike,
    gravity_n_m: npt.ArrayLike,
    gravity_derivative: npt.ArrayLike,
    params: PostureParams,
) -> FloatArray:
    """T_p [N·m], shape (4,), before the null-space projection of eq. (9) (see module doc)."""
    if not params.enabled:
        return np.zeros(4)
    g = np.asarray(gravity_n_m, dtype=np.float64)
    tp: FloatArray = (
        -params.effort_gain_rad * effort_gradient(g, gravity_derivative, params.activation_n_m)
        - params.limit_stiffness_n_m_per_rad * limit_spring_gradient(q_rad, params)
        - params.damping_n_m_s_per_rad * np.asarray(v_rad_per_s, dtype=np.float64)
    )
    if params.null_space_gravity:
        tp = tp + g
    return tp


def posture_potential_gradient(
    q_rad: npt.ArrayLike,
    gravity_n_m: npt.ArrayLike,
    gravity_derivative: npt.ArrayLike,
    params: PostureParams,
) -> FloatArray:
    """∇Φ [N·m/rad], shape (4,): the null-space torque balance at rest is Nᵀ ∇Φ = 0.

    Φ = g_U U_p + k_lim B, plus the potential energy (∇ = G) when the null space is not
    gravity-compensated; with the posture torque off, Φ is the potential energy alone.
    """
    g = np.asarray(gravity_n_m, dtype=np.float64)
    if not params.enabled:
        return np.array(g)
    grad: FloatArray = params.effort_gain_rad * effort_gradient(
        g, gravity_derivative, params.activation_n_m
    ) + params.limit_stiffness_n_m_per_rad * limit_spring_gradient(q_rad, params)
    if not params.null_space_gravity:
        grad = grad + g
    return grad
