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
class DriveEmulationConfig:
    """The drive electronics and the drive (gear) side friction of the emulated arm."""

    current_loop_time_constant_s: float = field(
        metadata=bounds(ge=0.0, le=0.1, doc="first-order current-loop lag; 0 = ideal")
    )
    coulomb_friction_n_m: Vec4 = field(
        metadata=bounds(ge=0.0, le=10.0, doc="nominal drive-side Coulomb friction per joint")
    )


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


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """The emulated BERT II arm: physics, sensors, outside world, faults."""

    seed: int = field(metadata=bounds(ge=0))
    timestep_s: float = field(metadata=bounds(gt=0.0, le=0.001))
    initial_position_deg: Vec4 = field(metadata=bounds(ge=-360.0, le=360.0))
    drive: DriveEmulationConfig
    model_error: ModelErrorConfig
    sensors: SensorsEmulationConfig
    world: WorldConfig
