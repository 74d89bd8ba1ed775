"""The typed schema of berthil's configuration (``config/*.yaml``).

Every value carries its unit in its name; ``config/default.yaml`` holds the
defaults and the documentation of each value. Paths are relative to the
repository root unless absolute.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from berthil.config.calibration_schema import CalibrationConfig
from berthil.config.driver_schema import FEEDBACK_TIMEOUT_PERIOD_FRACTION, DriverConfig
from berthil.config.emulator_schema import EmulatorConfig
from berthil.config.session_schema import SessionConfig
from berthil.config.telemetry_schema import LogConfig, TelemetryConfig
from berthil.config.typed import bounds
from berthil.errors import ConfigError

Vec3 = tuple[float, float, float]
MakeError = Callable[[str, str], ConfigError]

WATCHDOG_MIN_PERIODS = 2
"""The drives' command watchdog (0x2201) must allow at least this many control periods."""
WATCHDOG_MAX_PERIODS = 25
"""... and at most this many: a silent master leaves current on the arm this long (50 ms at
500 Hz; the Franka research interface stops after ~3 lost packets at 1 kHz)."""


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Which arm model file both MuJoCo and pinocchio load."""

    mjcf_path: str


@dataclass(frozen=True, slots=True)
class DrivesConfig:
    """Where the drives' parameters (torque constant, gear, encoder, bridge) live."""

    params_path: str


@dataclass(frozen=True, slots=True)
class BusConfig:
    """The CAN bus and the cyclic exchange on it (see drivers/README.md)."""

    interface: str | None  # python-can interface; null: python-can's own config decides
    channel: str | None  # null: python-can's own config decides
    bitrate_bit_per_s: int = field(metadata=bounds(ge=10_000, le=1_000_000))
    node_ids: tuple[int, ...] = field(metadata=bounds(ge=1, le=127))
    control_rate_hz: float = field(metadata=bounds(gt=0.0, le=10_000.0))
    tpdo2_every_n_syncs: int = field(metadata=bounds(ge=1, le=240))
    heartbeat_producer_time_ms: int = field(metadata=bounds(ge=10, le=65_535))
    heartbeat_consumer_time_ms: int = field(metadata=bounds(ge=10, le=65_535))
    accept_overload: bool

    def validate(self, make_error: MakeError) -> None:
        if not self.node_ids:
            raise make_error("node_ids", "at least one drive node id is required")
        if len(set(self.node_ids)) != len(self.node_ids):
            raise make_error("node_ids", f"node ids must be unique, got {list(self.node_ids)}")
        if self.heartbeat_consumer_time_ms <= self.heartbeat_producer_time_ms:
            raise make_error(
                "heartbeat_consumer_time_ms",
                f"must exceed heartbeat_producer_time_ms ({self.heartbeat_producer_time_ms} ms),"
                f" got {self.heartbeat_consumer_time_ms} ms",
            )


@dataclass(frozen=True, slots=True)
class ReferenceModelConfig:
    """Reference mass-spring-damper of eq. (8), diagonal per Cartesian axis x, y, z."""

    mass_kg: Vec3 = field(metadata=bounds(gt=0.0))
    damping_n_s_per_m: Vec3 = field(metadata=bounds(ge=0.0))
    stiffness_n_per_m: Vec3 = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class AdaptiveGainsConfig:
    """Gains of the adaptive control law eqs. (3)-(7), (12)-(16); diagonals per axis."""

    lambda_per_s: Vec3 = field(metadata=bounds(gt=0.0))
    k_n_s_per_m: float = field(metadata=bounds(gt=0.0))
    k_beta_f: Vec3 = field(metadata=bounds(ge=0.0))
    k_beta_a: Vec3 = field(metadata=bounds(ge=0.0))
    k_beta_b: Vec3 = field(metadata=bounds(ge=0.0))
    k_beta_k: Vec3 = field(metadata=bounds(ge=0.0))
    k_alpha0_per_s: float = field(metadata=bounds(ge=0.0))
    k_alpha1_per_m: float = field(metadata=bounds(ge=0.0))
    k_alpha2_per_n_s: float = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class AntiWindupConfig:
    """Anti-windup compensator, eqs. (10), (11), (17)."""

    k_f_n: float = field(metadata=bounds(gt=0.0))
    delta: float = field(metadata=bounds(gt=0.0))


@dataclass(frozen=True, slots=True)
class PostureConfig:
    """Null-space posture control, eq. (9): effort minimisation plus damping."""

    gain: float = field(metadata=bounds(ge=0.0))
    damping_n_m_s_per_rad: float = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    reference: ReferenceModelConfig
    gains: AdaptiveGainsConfig
    anti_windup: AntiWindupConfig
    posture: PostureConfig


@dataclass(frozen=True, slots=True)
class BerthilConfig:
    """The whole configuration of a berthil process."""

    model: ModelConfig
    drives: DrivesConfig
    bus: BusConfig
    driver: DriverConfig
    controller: ControllerConfig
    emulator: EmulatorConfig
    calibration: CalibrationConfig
    telemetry: TelemetryConfig
    log: LogConfig
    session: SessionConfig

    def validate(self, make_error: MakeError) -> None:
        """Values that are each in range but unsafe together (see drivers/README.md)."""
        period_s = 1.0 / self.bus.control_rate_hz
        period_ms = 1000.0 * period_s
        rate = f"bus.control_rate_hz = {self.bus.control_rate_hz:g} Hz"
        timeout_s = self.driver.feedback_timeout_s
        if timeout_s is not None and timeout_s >= period_s:
            raise make_error(
                "driver.feedback_timeout_s",
                f"{timeout_s:g} s must be below the control period 1 / bus.control_rate_hz ="
                f" {period_s:g} s ({rate}): a cycle must end before the next SYNC is due;"
                f" null waits {FEEDBACK_TIMEOUT_PERIOD_FRACTION:g} of the period",
            )
        watchdog_ms = self.driver.command_watchdog_time_ms
        lo_ms = WATCHDOG_MIN_PERIODS * period_ms
        hi_ms = WATCHDOG_MAX_PERIODS * period_ms
        if not lo_ms <= watchdog_ms <= hi_ms:
            raise make_error(
                "driver.command_watchdog_time_ms",
                f"{watchdog_ms} ms must be {WATCHDOG_MIN_PERIODS} to {WATCHDOG_MAX_PERIODS}"
                f" control periods ({lo_ms:g} to {hi_ms:g} ms at {rate}): shorter trips on"
                " one late cycle, longer keeps current on the arm after the master is gone",
            )
