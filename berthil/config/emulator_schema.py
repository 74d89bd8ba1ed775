"""Config schema of the drive emulator (``emulator:`` in config/default.yaml).

The emulated plant is the model file (``model.mjcf_path``) changed on purpose by
``model_error``: the controller's nominal model stays the file. Per-joint tuples are
in the model's joint order (shoulder flexion, shoulder abduction, humeral rotation,
elbow flexion); vectors in the base frame (x forward, y left, z up).

There are no defaults here: every value lives, with a comment, in config/default.yaml.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from berthil.config.typed import bounds
from berthil.errors import ConfigError

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
MakeErrorFn = Callable[[str, str], ConfigError]

#: Largest clamp/obstacle stiffness accepted [N/m]. The world's springs are explicit in
#: time. The arm's smallest Cartesian inertia at the hand (armature included) is about
#: 0.64 kg, so at a 1 ms step k·dt²/m <= 0.16, far inside the stability limit of 4.
MAX_WORLD_STIFFNESS_N_PER_M = 1.0e5
#: Largest clamp/obstacle damping accepted [N·s/m]: c·dt/m <= 1.6 < 2 (explicit damper).
MAX_WORLD_DAMPING_N_S_PER_M = 1.0e3


@dataclass(frozen=True, slots=True)
class BrakeConfig:
    """A holding brake per joint on the drive side, engaged while its drive is disabled.

    Nothing about the real BERT II arm's brakes is published: the holding torques are
    ASSUMED (above the largest gravity torque of each joint, see models/README.md).
    """

    enabled: bool
    holding_torque_n_m: Vec4 = field(
        metadata=bounds(ge=0.0, le=100.0, doc="static torque the engaged brake holds")
    )


@dataclass(frozen=True, slots=True)
class DriveEmulationConfig:
    """The drive electronics and the drive (gear) side friction of the emulated arm."""

    current_loop_time_constant_s: float = field(
        metadata=bounds(ge=0.0, le=0.1, doc="first-order current-loop lag; 0 = ideal")
    )
    coulomb_friction_n_m: Vec4 = field(
        metadata=bounds(ge=0.0, le=10.0, doc="nominal drive-side Coulomb friction per joint")
    )
    brake: BrakeConfig


@dataclass(frozen=True, slots=True)
class ModelErrorConfig:
    """Deliberate differences between the emulated plant and the model file."""

    link_mass_scale: dict[str, float] = field(
        metadata=bounds(gt=0.0, le=10.0, doc="per body name; bodies not listed keep 1.0")
    )
    link_inertia_scale: dict[str, float] = field(
        metadata=bounds(gt=0.0, le=10.0, doc="per body name; rotational inertia about the COM")
    )
    damping_scale: Vec4 = field(
        metadata=bounds(ge=0.0, le=10.0, doc="x the model file's joint damping (viscous)")
    )
    friction_scale: Vec4 = field(
        metadata=bounds(ge=0.0, le=10.0, doc="x drive.coulomb_friction_n_m")
    )
    armature_scale: Vec4 = field(
        metadata=bounds(ge=0.0, le=10.0, doc="x the model file's rotor armature")
    )
    payload_mass_kg: float = field(
        metadata=bounds(ge=0.0, le=10.0, doc="unmodelled point mass at the end effector")
    )


@dataclass(frozen=True, slots=True)
class BridgeEmulationConfig:
    """The strain-gauge bridges' true calibration (unknown to the controller) and noise."""

    noise_sigma_counts: float = field(metadata=bounds(ge=0.0, le=1000.0))
    scale_spread_fraction: float = field(
        metadata=bounds(ge=0.0, le=0.5, doc="true scale = nominal x (1 + U(-f, f))")
    )
    offset_spread_counts: float = field(
        metadata=bounds(ge=0.0, le=10000.0, doc="true offset = U(-o, o)")
    )
    scale_counts_per_n_m: Vec4 | None = field(
        metadata=bounds(gt=0.0, le=1.0e6, doc="fixes the true scales; null: drawn")
    )
    offset_counts: Vec4 | None = field(
        metadata=bounds(ge=-30000.0, le=30000.0, doc="fixes the true offsets; null: drawn")
    )


@dataclass(frozen=True, slots=True)
class SensorsEmulationConfig:
    """What the drives measure and how (encoder, velocity estimate, torque bridge)."""

    velocity_cutoff_hz: float | None = field(
        metadata=bounds(gt=0.0, le=10000.0, doc="drive's velocity low-pass; null: none")
    )
    bridge: BridgeEmulationConfig


@dataclass(frozen=True, slots=True)
class ForceEventConfig:
    """A scripted force on the hand, at the end_effector site, in the base frame.

    ``step``: ``peak_force_n`` on [start, start + duration) (``duration_s`` null: forever).
    ``ramp``: rises linearly from 0 at start to the peak at start + duration, then ends
    (0); follow it with a ``step`` starting at the ramp's end for a ramp-and-hold.
    ``pulse``: half sine, 0 → peak → 0 over [start, start + duration).
    """

    profile: Literal["step", "ramp", "pulse"]
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0))
    peak_force_n: Vec3 = field(metadata=bounds(ge=-1000.0, le=1000.0))

    def validate(self, make_error: MakeErrorFn) -> None:
        if self.profile != "step" and self.duration_s is None:
            raise make_error("duration_s", f"a {self.profile} needs a duration, got null")


@dataclass(frozen=True, slots=True)
class PayloadEventConfig:
    """A mass hung at the end effector (weight m·g at the hand, point-mass inertia)."""

    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0, doc="null: stays"))
    mass_kg: float = field(metadata=bounds(gt=0.0, le=10.0))


@dataclass(frozen=True, slots=True)
class ClampEventConfig:
    """The hand held in place by a spring-damper anchored where the hand is at the start."""

    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0, doc="null: never released"))
    stiffness_n_per_m: float = field(metadata=bounds(gt=0.0, le=MAX_WORLD_STIFFNESS_N_PER_M))
    damping_n_s_per_m: float = field(metadata=bounds(ge=0.0, le=MAX_WORLD_DAMPING_N_S_PER_M))


@dataclass(frozen=True, slots=True)
class ObstacleEventConfig:
    """A half-space the hand can press into: a plane through a point with a normal.

    The normal points out of the obstacle (towards free space). While the hand is
    inside, the force on it is ``max(0, k·depth − c·(velocity·n))·n``.
    """

    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0, doc="null: stays"))
    point_in_base_m: Vec3 = field(metadata=bounds(ge=-10.0, le=10.0))
    normal_in_base: Vec3 = field(metadata=bounds(ge=-1.0e3, le=1.0e3))
    stiffness_n_per_m: float = field(metadata=bounds(gt=0.0, le=MAX_WORLD_STIFFNESS_N_PER_M))
    damping_n_s_per_m: float = field(metadata=bounds(ge=0.0, le=MAX_WORLD_DAMPING_N_S_PER_M))

    def validate(self, make_error: MakeErrorFn) -> None:
        if math.hypot(*self.normal_in_base) < 1e-9:
            raise make_error("normal_in_base", "the normal must not be the zero vector")


@dataclass(frozen=True, slots=True)
class WorldConfig:
    """The scripted outside world: lists of timed events (times from emulator reset)."""

    forces: tuple[ForceEventConfig, ...]
    payloads: tuple[PayloadEventConfig, ...]
    clamps: tuple[ClampEventConfig, ...]
    obstacles: tuple[ObstacleEventConfig, ...]


# ----------------------------------------------------------------------- bus-side faults

#: Frame kinds a frame fault can select (:class:`berthil.protocol.ids.FrameKind` values).
#: Drive -> master ("sent" by the emulator): tpdo1, tpdo2, emcy, heartbeat, sdo_response;
#: master -> drive ("received"): nmt, sync, rpdo1, sdo_request.
FrameKindName = Literal[
    "nmt",
    "sync",
    "rpdo1",
    "sdo_request",
    "tpdo1",
    "tpdo2",
    "emcy",
    "heartbeat",
    "sdo_response",
]
BridgeFaultName = Literal["stuck", "saturated_high", "saturated_low"]
MAX_NODE_ID = 127
MAX_COB_ID = 0x7FF


def _validate_selection(
    kinds: tuple[str, ...], node_ids: tuple[int, ...], make_error: MakeErrorFn
) -> None:
    if not kinds:
        raise make_error("kinds", "name at least one frame kind")
    if len(set(kinds)) != len(kinds):
        raise make_error("kinds", f"frame kinds must be unique, got {list(kinds)}")
    if len(set(node_ids)) != len(node_ids):
        raise make_error("node_ids", f"node ids must be unique, got {list(node_ids)}")


@dataclass(frozen=True, slots=True)
class FrameDropConfig:
    """Frames of the selected kinds and nodes are lost, each with probability ``rate``."""

    kinds: tuple[FrameKindName, ...]
    node_ids: tuple[int, ...] = field(metadata=bounds(ge=1, le=MAX_NODE_ID, doc="[]: all"))
    rate: float = field(metadata=bounds(ge=0.0, le=1.0, doc="probability per frame"))
    start_s: float = field(metadata=bounds(ge=0.0, doc="emulator time"))
    duration_s: float | None = field(metadata=bounds(gt=0.0, doc="null: forever"))
    max_frames: int | None = field(metadata=bounds(ge=1, doc="frames hit at most; null: all"))

    def validate(self, make_error: MakeErrorFn) -> None:
        _validate_selection(self.kinds, self.node_ids, make_error)


@dataclass(frozen=True, slots=True)
class FrameDelayConfig:
    """Selected frames are held back by ``delay_cycles`` SYNCs or ``delay_s`` (exactly one)."""

    kinds: tuple[FrameKindName, ...]
    node_ids: tuple[int, ...] = field(metadata=bounds(ge=1, le=MAX_NODE_ID, doc="[]: all"))
    rate: float = field(metadata=bounds(ge=0.0, le=1.0))
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0))
    max_frames: int | None = field(metadata=bounds(ge=1))
    delay_cycles: int | None = field(metadata=bounds(ge=1, le=100_000, doc="SYNCs"))
    delay_s: float | None = field(metadata=bounds(gt=0.0, le=60.0, doc="emulator time"))

    def validate(self, make_error: MakeErrorFn) -> None:
        _validate_selection(self.kinds, self.node_ids, make_error)
        if (self.delay_cycles is None) == (self.delay_s is None):
            raise make_error(
                "delay_cycles", "set exactly one of delay_cycles and delay_s (the other null)"
            )


@dataclass(frozen=True, slots=True)
class FrameDuplicateConfig:
    """Selected frames go out (or are handled) twice in a row."""

    kinds: tuple[FrameKindName, ...]
    node_ids: tuple[int, ...] = field(metadata=bounds(ge=1, le=MAX_NODE_ID, doc="[]: all"))
    rate: float = field(metadata=bounds(ge=0.0, le=1.0))
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0))
    max_frames: int | None = field(metadata=bounds(ge=1))

    def validate(self, make_error: MakeErrorFn) -> None:
        _validate_selection(self.kinds, self.node_ids, make_error)


@dataclass(frozen=True, slots=True)
class FrameCorruptConfig:
    """``flip_bits`` random data bits of selected frames are flipped.

    ``keep_crc``: the E2E CRC-8 is recomputed, so the frame passes the receiver's CRC
    check with wrong content; false: the CRC is guaranteed to fail.
    """

    kinds: tuple[FrameKindName, ...]
    node_ids: tuple[int, ...] = field(metadata=bounds(ge=1, le=MAX_NODE_ID, doc="[]: all"))
    rate: float = field(metadata=bounds(ge=0.0, le=1.0))
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0))
    max_frames: int | None = field(metadata=bounds(ge=1))
    flip_bits: int = field(metadata=bounds(ge=1, le=56))
    keep_crc: bool

    def validate(self, make_error: MakeErrorFn) -> None:
        _validate_selection(self.kinds, self.node_ids, make_error)


@dataclass(frozen=True, slots=True)
class BridgeFaultEventConfig:
    """A strain-gauge bridge of one drive fails (silently: the drive sends no EMCY)."""

    node_id: int = field(metadata=bounds(ge=1, le=MAX_NODE_ID))
    mode: BridgeFaultName
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0, doc="null: stays broken"))


@dataclass(frozen=True, slots=True)
class DriveFaultEventConfig:
    """A drive latches a fault: power stage off, fault bits, EMCY ``error_code``."""

    node_id: int = field(metadata=bounds(ge=1, le=MAX_NODE_ID))
    error_code: int = field(metadata=bounds(ge=0x0001, le=0xFFFF, doc="EMCY code"))
    start_s: float = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class PowerCycleEventConfig:
    """A drive resets by itself (a brown-out): boot-up heartbeat, EDS defaults back, switch
    on disabled; self-starting (``auto_operational``) drives go straight to OPERATIONAL."""

    node_id: int = field(metadata=bounds(ge=1, le=MAX_NODE_ID))
    start_s: float = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class HeartbeatLossEventConfig:
    """A drive stops producing heartbeats (everything else keeps working)."""

    node_id: int = field(metadata=bounds(ge=1, le=MAX_NODE_ID))
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float | None = field(metadata=bounds(gt=0.0, doc="null: never again"))


@dataclass(frozen=True, slots=True)
class BabbleEventConfig:
    """A babbling node floods the bus with one identifier, bounded in time and count."""

    cob_id: int = field(metadata=bounds(ge=0, le=MAX_COB_ID, doc="low = high priority"))
    rate_hz: float = field(metadata=bounds(gt=0.0, le=1.0e5, doc="frames per second"))
    start_s: float = field(metadata=bounds(ge=0.0))
    duration_s: float = field(metadata=bounds(gt=0.0, le=3600.0))
    max_frames: int = field(metadata=bounds(ge=1, le=10_000_000))


@dataclass(frozen=True, slots=True)
class FaultsConfig:
    """Scripted bus-side faults (times are emulator time from start) and their seed."""

    seed: int = field(metadata=bounds(ge=0, doc="random stream of the frame faults"))
    drop: tuple[FrameDropConfig, ...]
    delay: tuple[FrameDelayConfig, ...]
    duplicate: tuple[FrameDuplicateConfig, ...]
    corrupt: tuple[FrameCorruptConfig, ...]
    bridges: tuple[BridgeFaultEventConfig, ...]
    drive_faults: tuple[DriveFaultEventConfig, ...]
    power_cycles: tuple[PowerCycleEventConfig, ...]
    heartbeat_loss: tuple[HeartbeatLossEventConfig, ...]
    babble: tuple[BabbleEventConfig, ...]


@dataclass(frozen=True, slots=True)
class TruthConfig:
    """Ground-truth publication (a channel the controller never reads)."""

    rate_hz: float = field(
        metadata=bounds(gt=0.0, le=10_000.0, doc="most snapshots per second of emulator time")
    )


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """The emulated BERT II arm: physics, sensors, outside world, bus behaviour, faults."""

    seed: int = field(metadata=bounds(ge=0))
    timestep_s: float = field(metadata=bounds(gt=0.0, le=0.001))
    initial_position_deg: Vec4 = field(metadata=bounds(ge=-360.0, le=360.0))
    drive: DriveEmulationConfig
    model_error: ModelErrorConfig
    sensors: SensorsEmulationConfig
    world: WorldConfig
    mode: Literal["lockstep", "realtime"]
    eds_path: str
    auto_operational: bool
    command_max_lost_frames: int = field(metadata=bounds(ge=0, le=14))
    realtime_max_catch_up_periods: int = field(metadata=bounds(ge=1, le=1000))
    truth: TruthConfig
    faults: FaultsConfig

    def validate(self, make_error: MakeErrorFn) -> None:
        if not self.eds_path:
            raise make_error("eds_path", "must name the drives' EDS file")
