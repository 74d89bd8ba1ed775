"""Ground truth of the emulated arm: what really happened, for scoring, never for control.

The bus layer publishes it on a separate channel; the controller must not read it.
Pure (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """One snapshot after a control period (arrays are copies, joint order, base frame).

    Positions and velocities refer to ``time_s`` (the end of the period); forces and
    torques to the last physics step ``[time_s − timestep_s, time_s)``.

    Attributes:
        time_s: simulated time since reset [s].
        q_rad: joint angles [rad], shape (n,).
        v_rad_per_s: joint velocities [rad/s], shape (n,).
        qacc_rad_per_s2: joint accelerations over the last physics step [rad/s²], (n,).
        position_ee_in_base: end_effector site position [m], shape (3,).
        velocity_ee_in_base: its linear velocity [m/s], shape (3,).
        force_on_hand_in_base_n: sum of the world's forces ON the hand [N], shape (3,):
            pushes, clamp, obstacle and the static weight m·g of hung payloads (not the
            model-error payload, which belongs to the plant).
        payload_mass_kg: mass hung by the world at the hand [kg].
        motor_torque_n_m: motor torque at the joint, current × k_t × gear [N·m], (n,).
        sensor_torque_n_m: torque through each strain gauge (before scale, offset,
            noise, rounding) [N·m], shape (n,).
        applied_current_ma: current the drives apply (after limit and lag) [mA], (n,).
        current_limit_active: commands clamped by the current limit, bool (n,).
        bridge_scale_counts_per_n_m: the bridges' TRUE scales [counts/(N·m)], (n,).
        bridge_offset_counts: the bridges' TRUE offsets [counts], (n,).
        bridge_faults: each bridge's fault name (``"none"`` when healthy).
        active_events: labels of the world events active over the last physics step.
        brake_engaged: the holding brakes engaged over the last period (drive
            disabled), bool (n,); all False where the constructor was not told.
    """

    time_s: float
    q_rad: FloatArray
    v_rad_per_s: FloatArray
    qacc_rad_per_s2: FloatArray
    position_ee_in_base: FloatArray
    velocity_ee_in_base: FloatArray
    force_on_hand_in_base_n: FloatArray
    payload_mass_kg: float
    motor_torque_n_m: FloatArray
    sensor_torque_n_m: FloatArray
    applied_current_ma: FloatArray
    current_limit_active: npt.NDArray[np.bool_]
    bridge_scale_counts_per_n_m: FloatArray
    bridge_offset_counts: FloatArray
    bridge_faults: tuple[str, ...]
    active_events: tuple[str, ...]
    brake_engaged: npt.NDArray[np.bool_] = field(
        default_factory=lambda: np.zeros(4, dtype=np.bool_)
    )

    @property
    def f_ext_paper_n(self) -> FloatArray:
        """The paper's sensed force ``F_ext`` (section IV.A) = −force on the hand [N], (3,)."""
        return -np.asarray(self.force_on_hand_in_base_n)
