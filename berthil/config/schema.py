"""The typed schema of berthil's configuration (``config/*.yaml``).

Every value carries its unit in its name; ``config/default.yaml`` holds the
defaults and the documentation of each value. Paths are relative to the
repository root unless absolute.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from berthil.config.calibration_schema import CalibrationConfig
from berthil.config.driver_schema import FEEDBACK_TIMEOUT_PERIOD_FRACTION, DriverConfig
from berthil.config.emulator_schema import EmulatorConfig
from berthil.config.session_schema import SessionConfig
from berthil.config.telemetry_schema import LogConfig, TelemetryConfig
from berthil.config.typed import bounds
from berthil.errors import ConfigError

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
MakeError = Callable[[str, str], ConfigError]

WATCHDOG_MIN_PERIODS = 2
"""The drives' command watchdog (0x2201) must allow at least this many control periods."""
WATCHDOG_MAX_PERIODS = 25
"""... and at most this many: a silent master leaves current on the arm this long (50 ms at
500 Hz; the Franka research interface stops after ~3 lost packets at 1 kHz)."""
HEARTBEAT_MARGIN_FRACTION = 0.5
"""The heartbeat consumer time must exceed the producer time by at least this fraction of
it (CiA 301 only asks for "more"; 1.5 x is common practice: a heartbeat late by a jitter
or a busy cycle is no lost drive) ..."""
HEARTBEAT_MARGIN_PERIODS = 3
"""... and by at least this many control periods (heartbeats are produced and their age is
judged once per cycle, so each end adds up to one period)."""
ENABLE_MIN_PERIODS = 10
"""``driver.enable_timeout_s`` must allow this many control periods: the enable sequence is
three commands one cycle apart, then the drives report; a lost frame restarts it."""
CURRENT_LOOP_SETTLE_TIME_CONSTANTS = 5.0
"""``driver.applied_current_window_cycles`` must span the emulated current loop's settling
(this many time constants, e^-5 < 1 %) besides the cycle the command is latched in."""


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
        producer_ms = self.heartbeat_producer_time_ms
        period_ms = 1000.0 / self.control_rate_hz
        margin_ms = max(
            HEARTBEAT_MARGIN_FRACTION * producer_ms, HEARTBEAT_MARGIN_PERIODS * period_ms
        )
        if self.heartbeat_consumer_time_ms < producer_ms + margin_ms:
            raise make_error(
                "heartbeat_consumer_time_ms",
                f"must exceed heartbeat_producer_time_ms ({producer_ms} ms) by at least"
                f" {margin_ms:g} ms (the larger of {HEARTBEAT_MARGIN_FRACTION:g} x the producer"
                f" time and {HEARTBEAT_MARGIN_PERIODS} control periods at"
                f" {self.control_rate_hz:g} Hz): >= {producer_ms + margin_ms:g} ms, got"
                f" {self.heartbeat_consumer_time_ms} ms",
            )


@dataclass(frozen=True, slots=True)
class ReferenceModelConfig:
    """Reference mass-spring-damper of eq. (8), diagonal per Cartesian axis x, y, z."""

    mass_kg: Vec3 = field(metadata=bounds(gt=0.0))
    damping_n_s_per_m: Vec3 = field(metadata=bounds(ge=0.0))
    stiffness_n_per_m: Vec3 = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class ForgettingConfig:
    """Forgetting factor of one adaptive estimate, eq. (16) (eqs. (4)-(7) without the DZ
    term): K_α = K_α0 + K_α1 ‖Ẋ‖ + K_α2 DZ(‖F‖), each a diagonal per axis x, y, z."""

    k_alpha0_per_s: Vec3 = field(metadata=bounds(ge=0.0))
    k_alpha1_per_m: Vec3 = field(metadata=bounds(ge=0.0))
    k_alpha2_per_n_s: Vec3 = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class AdaptiveGainsConfig:
    """Gains of the adaptive control law, eqs. (3)-(7) and (12)-(16); diagonals per axis.

    K_β units follow from each law: f̂ [N] (4), Â [kg] (5), B̂ and K̂ [N·s/m] (6), (7).
    """

    lambda_per_s: Vec3 = field(metadata=bounds(gt=0.0))
    k_n_s_per_m: float = field(metadata=bounds(gt=0.0))
    k_beta_f_n_per_m: Vec3 = field(metadata=bounds(ge=0.0))
    k_beta_a_kg_s2_per_m2: Vec3 = field(metadata=bounds(ge=0.0))
    k_beta_b_kg_per_m2: Vec3 = field(metadata=bounds(ge=0.0))
    k_beta_k_kg_per_m2: Vec3 = field(metadata=bounds(ge=0.0))
    forgetting_f: ForgettingConfig
    forgetting_a: ForgettingConfig
    forgetting_b: ForgettingConfig
    forgetting_k: ForgettingConfig
    initial_estimates: Literal["model", "zero"]
    task_gravity_feedforward: bool


@dataclass(frozen=True, slots=True)
class AntiWindupConfig:
    """Anti-windup compensator, eqs. (10)-(17), and the bound on the approach speed ‖Λe‖
    (not in the paper); ``enabled: false`` runs eqs. (3)-(7) alone, without either."""

    enabled: bool
    k_f_n: float = field(metadata=bounds(gt=0.0))
    delta: float = field(metadata=bounds(gt=0.0))
    approach_speed_m_per_s: float | None = field(
        metadata=bounds(gt=0.0, doc="null: ‖Λe‖ unbounded, as in the paper")
    )


@dataclass(frozen=True, slots=True)
class PostureConfig:
    """Null-space posture torque of eq. (9): effort minimisation, limit band, damping."""

    enabled: bool
    effort_gain_rad: float = field(metadata=bounds(ge=0.0))
    activation_n_m: Vec4 = field(metadata=bounds(gt=0.0))
    damping_n_m_s_per_rad: float = field(metadata=bounds(ge=0.0))
    null_space_gravity: bool
    limit_band_deg: float = field(metadata=bounds(ge=0.0, le=45.0))
    limit_stiffness_n_m_per_rad: float = field(metadata=bounds(ge=0.0))


@dataclass(frozen=True, slots=True)
class ControllerSafetyConfig:
    """Bounds the controller's safety layer enforces (a breach is a controlled stop)."""

    joint_limit_margin_deg: float = field(metadata=bounds(ge=0.0, le=10.0))
    cartesian_speed_limit_m_per_s: float = field(metadata=bounds(gt=0.0))
    f_ext_bound_n: float = field(metadata=bounds(gt=0.0))
    f_hat_bound_n: float = field(metadata=bounds(gt=0.0))
    a_hat_bound_kg: float = field(metadata=bounds(gt=0.0))
    b_hat_bound_n_s_per_m: float = field(metadata=bounds(gt=0.0))
    k_hat_bound_n_s_per_m: float = field(metadata=bounds(gt=0.0))
    stop_hold_s: float = field(metadata=bounds(ge=0.0, le=60.0))


@dataclass(frozen=True, slots=True)
class StateEstimateConfig:
    """The loop's state estimate between the feedback and the control law."""

    f_ext_enabled: bool
    f_ext_cutoff_hz: float = field(metadata=bounds(ge=0.0, le=1000.0))
    compensate_link_dynamics: bool
    acceleration_cutoff_hz: float = field(metadata=bounds(gt=0.0, le=1000.0))


@dataclass(frozen=True, slots=True)
class TrajectoryConfig:
    """The reference trajectory X_r(t) of eq. (8), times from the controller's start."""

    kind: Literal["hold", "circle_xz"]
    center_in_base_m: Vec3 | None
    radius_m: float = field(metadata=bounds(ge=0.0, le=0.5))
    frequency_hz: float = field(metadata=bounds(ge=0.0, le=5.0))
    approach_s: float = field(metadata=bounds(gt=0.0, le=60.0))
    spin_up_s: float = field(metadata=bounds(gt=0.0, le=60.0))
    path_margin_deg: float = field(metadata=bounds(ge=0.0, le=45.0))
    path_check_step_s: float = field(metadata=bounds(gt=0.0, le=1.0))

    def validate(self, make_error: MakeError) -> None:
        if self.kind == "circle_xz" and self.center_in_base_m is None:
            raise make_error("center_in_base_m", "a circle_xz trajectory needs its centre [m]")


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    duration_s: float = field(metadata=bounds(gt=0.0, le=86400.0))
    reference: ReferenceModelConfig
    gains: AdaptiveGainsConfig
    anti_windup: AntiWindupConfig
    posture: PostureConfig
    estimate: StateEstimateConfig
    safety: ControllerSafetyConfig
    trajectory: TrajectoryConfig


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
        d = self.driver
        if d.max_missed_cycles + 1 > WATCHDOG_MAX_PERIODS:
            raise make_error(
                "driver.max_missed_cycles",
                f"{d.max_missed_cycles}: the master would go on commanding on held feedback for"
                f" {(d.max_missed_cycles + 1) * period_ms:g} ms ({rate}); like a silent master"
                f" (the command watchdog), a blind one may last at most {WATCHDOG_MAX_PERIODS}"
                f" control periods: at most {WATCHDOG_MAX_PERIODS - 1}",
            )
        if d.enable_timeout_s < ENABLE_MIN_PERIODS * period_s:
            raise make_error(
                "driver.enable_timeout_s",
                f"{d.enable_timeout_s:g} s is below {ENABLE_MIN_PERIODS} control periods"
                f" ({ENABLE_MIN_PERIODS * period_s:g} s at {rate}): the enable sequence takes"
                " 4 cycles and restarts after a lost frame",
            )
        tau_s = self.emulator.drive.current_loop_time_constant_s
        window_s = (d.applied_current_window_cycles - 1) * period_s
        if window_s < CURRENT_LOOP_SETTLE_TIME_CONSTANTS * tau_s:
            need = math.ceil(CURRENT_LOOP_SETTLE_TIME_CONSTANTS * tau_s / period_s - 1e-9) + 1
            raise make_error(
                "driver.applied_current_window_cycles",
                f"{d.applied_current_window_cycles} cycles do not cover the emulated current"
                f" loop (emulator.drive.current_loop_time_constant_s = {tau_s:g} s settles in"
                f" {CURRENT_LOOP_SETTLE_TIME_CONSTANTS:g} x that at {rate}): at least {need},"
                " or the applied-current check faults on a healthy drive",
            )
