"""The messages of the key space ``berthil/<robot>/...``: one schema per key, one encoding.

Every message is a :class:`msgspec.Struct` encoded as compact JSON by msgspec; its JSON
Schema is generated from the same Struct (:func:`json_schema`). The encoded bytes are
what Zenoh carries and what the MCAP session log stores (``message_encoding: json``,
``schema encoding: jsonschema``, schema name ``berthil.<Struct>``), so Foxglove opens a
log with named schemas and every numeric field plottable.

Units are in the field names (SI unless named otherwise); vectors are in the base frame
(x forward, y left, z up), shape (3,); joint arrays are in joint order (shoulder
flexion, shoulder abduction, humeral rotation, elbow flexion), shape (n,). A value that
is not available (an age before the first frame) is ``null``.

Pure: msgspec only (no Zenoh, no MCAP).
"""

from __future__ import annotations

import json
from typing import Any, Literal

import msgspec

Direction = Literal["rx", "tx"]
EventKind = Literal["state", "stop", "fault", "phase", "info", "warning", "telemetry"]


class ControlSample(msgspec.Struct, frozen=True, kw_only=True):
    """``…/control``: one per control cycle, written by the controller loop.

    While ``state`` is ``stopping`` (the joint hold of a controlled stop) the control law
    does not run: X, X_d, F_ext, the torques, c, DZ and the norms keep the values of the
    last ``running`` cycle; q, q̇ and the currents are the cycle's own.
    """

    cycle: int
    t_s: float
    """Session clock time of the cycle's feedback [s]."""
    state: str
    """Controller state name."""
    q_rad: list[float]
    v_rad_s: list[float]
    x_m: list[float]
    """Hand position X, from the measured joint angles [m], (3,)."""
    x_r_m: list[float]
    """Reference-model position X_r, eq. (8) [m], (3,)."""
    x_d_m: list[float]
    """Desired position X_d [m], (3,)."""
    f_ext_n: list[float]
    """Sensed external force, the paper's F_ext = −(force the environment applies to the
    hand) = the force the hand exerts on its environment [N], (3,): low-passed, as the
    law's eqs. (3) and (8) use it (``TruthSample.external_force_n`` is its truth)."""
    tau_measured_n_m: list[float]
    """Joint torques from the calibrated bridges [N·m], (n,)."""
    tau_gravity_n_m: list[float]
    """Gravity torques G(q) of the model [N·m], (n,)."""
    current_ma: list[float]
    """Commanded currents [mA], (n,)."""
    applied_current_ma: list[float]
    """Currents the drives report applied [mA], (n,)."""
    current_limit_ma: list[float]
    """Drive current limits [mA], (n,)."""
    saturated: list[bool]
    """Drive current limit active, (n,)."""
    c: float
    """Anti-windup scheduling factor c, eq. (11) (1: the adaptive law alone)."""
    dz: float
    """Dead-zone output DZ = max(‖F‖ − K_f, 0) of the anti-windup, eq. (10) [N]."""
    f_hat_norm: float
    """‖f̂‖ [N] (adaptive estimate of eq. (3))."""
    a_hat_norm: float
    """‖Â‖ (Frobenius) [kg]."""
    b_hat_norm: float
    """‖B̂‖ (Frobenius) [N·s/m]."""
    k_hat_norm: float
    """‖K̂‖ (Frobenius) [N·s/m]."""
    lateness_s: float
    """How late the cycle's SYNC went out against its deadline [s] (the real-time
    session's deadline monitor; 0 in lock-step)."""


class DriveStatusSample(msgspec.Struct, frozen=True, kw_only=True):
    """One drive in ``…/drives``."""

    node_id: int
    joint: str
    status: int
    """TPDO1 status bits (berthil.protocol.codec.StatusBit)."""
    statusword: int
    """CiA 402 statusword from the last TPDO2."""
    operation_enabled: bool
    fault: bool
    current_limit_active: bool
    watchdog_expired: bool
    fresh: bool
    age_s: float | None
    rejected: dict[str, int]
    """Rejected frames per reason (berthil.driver.health.RejectReason values)."""
    rejected_total: int
    accepted_fast: int
    accepted_slow: int
    missed_cycles: int
    missed_streak: int
    missed_slow: int
    heartbeats: int
    emergencies: int
    last_emcy_code: int | None
    heartbeat_age_s: float | None
    heartbeat_state: int | None


class BusHealthSample(msgspec.Struct, frozen=True, kw_only=True):
    """Bus-wide counters in ``…/drives``."""

    cycles: int
    degraded_cycles: int
    unknown_id: int
    error_frames: int
    bus_errors: int
    clamped_commands: int
    refused_commands: int
    late_frames: int


class DrivesSample(msgspec.Struct, frozen=True, kw_only=True):
    """``…/drives``: health, status bits and rejected-frame counters of every drive."""

    cycle: int
    t_s: float
    driver_state: str
    ok: bool
    degraded: bool
    drives: list[DriveStatusSample]
    bus: BusHealthSample
    faults: list[str]


class TruthSample(msgspec.Struct, frozen=True, kw_only=True):
    """``…/truth``: the emulator's ground truth (only when the emulator runs)."""

    cycle: int
    t_s: float
    sim_time_s: float
    hand_position_m: list[float]
    hand_velocity_m_s: list[float]
    external_force_n: list[float]
    """The paper's F_ext = −(force the environment applies to the hand) [N], (3,)
    (``GroundTruth.f_ext_paper_n``; the sign of ``ControlSample.f_ext_n``)."""
    payload_mass_kg: float
    q_rad: list[float]
    v_rad_s: list[float]
    motor_torque_n_m: list[float]
    sensor_torque_n_m: list[float]
    applied_current_ma: list[float]
    current_limit_active: list[bool]
    bridge_scale_counts_per_n_m: list[float]
    bridge_offset_counts: list[float]
    bridge_faults: list[str]
    active_events: list[str]


class Event(msgspec.Struct, frozen=True, kw_only=True):
    """``…/events``: state changes, faults, experiment phases."""

    t_s: float
    cycle: int | None
    kind: EventKind
    name: str
    detail: str = ""


class CanFrame(msgspec.Struct, frozen=True, kw_only=True):
    """One raw CAN frame as the master sent (``tx``) or received (``rx``) it."""

    t_s: float
    id: int
    dlc: int
    data: list[int]
    direction: Direction
    channel: str


class CanFrameBatch(msgspec.Struct, frozen=True, kw_only=True):
    """``…/can``: the frames of one flush (about one cycle), oldest first."""

    frames: list[CanFrame]


class FoxgloveTime(msgspec.Struct, frozen=True):
    sec: int
    nsec: int


class FoxgloveJointState(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    position: float
    velocity: float
    effort: float


class FoxgloveJointStates(msgspec.Struct, frozen=True, kw_only=True):
    """``foxglove.JointStates`` (log only, derived from ``…/control``) for the 3D panel."""

    timestamp: FoxgloveTime
    joints: list[FoxgloveJointState]


SCHEMA_NAMES: dict[type[msgspec.Struct], str] = {
    ControlSample: "berthil.ControlSample",
    DrivesSample: "berthil.DrivesSample",
    TruthSample: "berthil.TruthSample",
    Event: "berthil.Event",
    CanFrame: "berthil.CanFrame",
    CanFrameBatch: "berthil.CanFrameBatch",
    FoxgloveJointStates: "foxglove.JointStates",
}
"""The schema name of each message type (Foxglove recognises ``foxglove.*`` names)."""

_encoder = msgspec.json.Encoder()
encode = _encoder.encode


def can_frame_payload(
    t_s: float, arbitration_id: int, data: bytes, is_rx: bool, channel: str
) -> bytes:
    """The ``berthil.CanFrame`` bytes of one frame (the MCAP message and the Zenoh sample)."""
    return encode(
        CanFrame(
            t_s=t_s,
            id=arbitration_id,
            dlc=len(data),
            data=list(data),
            direction="rx" if is_rx else "tx",
            channel=channel,
        )
    )


"""Encode a message to its JSON bytes (deterministic: field order, shortest floats)."""


def decoder(cls: type[msgspec.Struct]) -> msgspec.json.Decoder[Any]:
    """A strict decoder of one message type."""
    return msgspec.json.Decoder(cls)


def _inline_refs(node: Any, defs: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline_refs(defs[ref.removeprefix("#/$defs/")], defs)
        return {k: _inline_refs(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline_refs(v, defs) for v in node]
    return node


def json_schema(cls: type[msgspec.Struct]) -> dict[str, Any]:
    """The JSON Schema of ``cls`` with every ``$ref`` inlined (no ``$defs``, Foxglove-safe)."""
    raw = msgspec.json.schema(cls)
    schema = _inline_refs(raw, raw.get("$defs", {}))
    schema["title"] = SCHEMA_NAMES[cls]
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return dict(schema)


def json_schema_bytes(cls: type[msgspec.Struct]) -> bytes:
    """:func:`json_schema` as the bytes stored in the MCAP Schema record."""
    return json.dumps(json_schema(cls), sort_keys=True).encode()


__all__ = [
    "SCHEMA_NAMES",
    "BusHealthSample",
    "CanFrame",
    "CanFrameBatch",
    "ControlSample",
    "Direction",
    "DriveStatusSample",
    "DrivesSample",
    "Event",
    "EventKind",
    "FoxgloveJointState",
    "FoxgloveJointStates",
    "FoxgloveTime",
    "TruthSample",
    "can_frame_payload",
    "decoder",
    "encode",
    "json_schema",
    "json_schema_bytes",
]
