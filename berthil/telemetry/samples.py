"""Build the messages of :mod:`berthil.telemetry.schemas` from berthil's own objects.

Numpy arrays become lists (``tolist``: a fraction of a µs each); NaN ages become ``None``.
(The control sample is packed in binary by the loop and built in the telemetry process:
:class:`~berthil.telemetry.wire.ControlCodec`.)
The builders read only what they are given, so the same inputs give the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from berthil.telemetry.schemas import (
    BusHealthSample,
    DrivesSample,
    DriveStatusSample,
    TruthSample,
)

if TYPE_CHECKING:
    from berthil.driver.client import FeedbackSet
    from berthil.driver.health import HealthSnapshot
    from berthil.emulator.truth import GroundTruth


def _list(a: Any) -> list[Any]:
    return a.tolist() if isinstance(a, np.ndarray) else list(a)


def _opt(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def drives_sample(
    fb: FeedbackSet, health: HealthSnapshot, joint_names: Sequence[str]
) -> DrivesSample:
    """A ``…/drives`` sample from one cycle's feedback and the client's health snapshot."""
    drives = []
    status = fb.status.tolist()
    statusword = fb.statusword.tolist()
    enabled = fb.operation_enabled.tolist()
    fault = fb.drive_fault.tolist()
    limit = fb.current_limit_active.tolist()
    watchdog = fb.watchdog_expired.tolist()
    fresh = fb.fresh.tolist()
    age = fb.age_s.tolist()
    for i, d in enumerate(health.drives):
        drives.append(
            DriveStatusSample(
                node_id=d.node_id,
                joint=joint_names[i] if i < len(joint_names) else str(d.node_id),
                status=status[i],
                statusword=statusword[i],
                operation_enabled=enabled[i],
                fault=fault[i],
                current_limit_active=limit[i],
                watchdog_expired=watchdog[i],
                fresh=fresh[i],
                age_s=_opt(age[i]),
                rejected=dict(d.rejected),
                rejected_total=d.rejected_total,
                accepted_fast=d.accepted_fast,
                accepted_slow=d.accepted_slow,
                missed_cycles=d.missed_cycles,
                missed_streak=d.missed_streak,
                missed_slow=d.missed_slow,
                heartbeats=d.heartbeats,
                emergencies=d.emergencies,
                last_emcy_code=d.last_emcy_code,
                heartbeat_age_s=_opt(d.heartbeat_age_s),
                heartbeat_state=d.heartbeat_state,
            )
        )
    return DrivesSample(
        cycle=fb.cycle,
        t_s=fb.t_s,
        driver_state=fb.state.value,
        ok=fb.ok,
        degraded=fb.degraded,
        drives=drives,
        bus=BusHealthSample(
            cycles=health.cycles,
            degraded_cycles=health.degraded_cycles,
            unknown_id=health.unknown_id,
            error_frames=health.error_frames,
            bus_errors=health.bus_errors,
            clamped_commands=health.clamped_commands,
            refused_commands=health.refused_commands,
            late_frames=health.late_frames,
        ),
        faults=[str(f) for f in fb.faults],
    )


def truth_sample(cycle: int, t_s: float, truth: GroundTruth) -> TruthSample:
    """A ``…/truth`` sample; ``external_force_n`` is the paper's F_ext = −force on the hand."""
    return TruthSample(
        cycle=int(cycle),
        t_s=float(t_s),
        sim_time_s=float(truth.time_s),
        hand_position_m=truth.position_ee_in_base.tolist(),
        hand_velocity_m_s=truth.velocity_ee_in_base.tolist(),
        external_force_n=truth.f_ext_paper_n.tolist(),
        payload_mass_kg=float(truth.payload_mass_kg),
        q_rad=truth.q_rad.tolist(),
        v_rad_s=truth.v_rad_per_s.tolist(),
        motor_torque_n_m=truth.motor_torque_n_m.tolist(),
        sensor_torque_n_m=truth.sensor_torque_n_m.tolist(),
        applied_current_ma=np.asarray(truth.applied_current_ma, dtype=float).tolist(),
        current_limit_active=np.asarray(truth.current_limit_active, dtype=bool).tolist(),
        bridge_scale_counts_per_n_m=truth.bridge_scale_counts_per_n_m.tolist(),
        bridge_offset_counts=truth.bridge_offset_counts.tolist(),
        bridge_faults=list(truth.bridge_faults),
        active_events=list(truth.active_events),
    )


__all__ = ["drives_sample", "truth_sample"]
