"""The arm's physics without the bus: MuJoCo plant, sensors and world, period by period.

:class:`ArmSimulation` is what the emulated drives (:class:`~berthil.emulator.runner.
EmulatedArm`, the CANopen side on a bus) wrap. Once per control period (one SYNC) they
call::

    readings = simulation.step_period(current_ma)   # int16 setpoints [mA], joint order
    truth = simulation.truth()                      # optional, separate channel

``readings`` are the integers the drives put on the bus (see
:class:`~berthil.emulator.sensors.SensorReadings`); the simulation has no clock of its
own: its time is simulated time (``time_s``), advanced only by ``step_period``.

Random streams: ``emulator.seed`` seeds a :class:`numpy.random.SeedSequence` whose
first child draws the true bridge calibration and whose second child draws the ADC
noise, so changing the noise level does not change the calibration.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from berthil.config.emulator_schema import EmulatorConfig
from berthil.config.schema import BerthilConfig
from berthil.drives import DriveSet
from berthil.emulator.errors import EmulatorError
from berthil.emulator.plant import ArmPlant
from berthil.emulator.sensors import (
    BridgeCalibration,
    BridgeFault,
    DriveSensors,
    SensorReadings,
    draw_bridge_calibration,
)
from berthil.emulator.truth import GroundTruth
from berthil.emulator.world import World
from berthil.errors import ConfigError
from berthil.paths import ARM_MODEL_PATH, resolve

FloatArray = npt.NDArray[np.float64]

_LIMIT_TOL_RAD = 1e-9


class ArmSimulation:
    """The MuJoCo arm with its drives' current path, sensors and the outside world (no bus).

    Args:
        config: the ``emulator`` config section.
        drives: drive parameters in the model's joint order.
        control_period_s: SYNC period [s]; an integer multiple of ``config.timestep_s``.
        mjcf_path: the arm model file.

    Not thread-safe: one thread (the runner's) calls every method.

    Raises:
        ControlPeriodError: the period does not fit the physics time step.
        ConfigError: the initial pose is outside the joint limits, or ``model_error``
            names an unknown body.
        ModelError: the model file does not match the drives.
    """

    def __init__(
        self,
        config: EmulatorConfig,
        drives: DriveSet,
        control_period_s: float,
        *,
        mjcf_path: str | Path = ARM_MODEL_PATH,
    ) -> None:
        self.config = config
        self.drives = drives
        calibration_seq, noise_seq = np.random.SeedSequence(config.seed).spawn(2)
        self.world = World(config.world)
        self.plant = ArmPlant(config, drives, control_period_s, self.world, mjcf_path)
        calibration = draw_bridge_calibration(
            config.sensors.bridge,
            drives.bridge_nominal_counts_per_n_m,
            np.random.default_rng(calibration_seq),
        )
        self.sensors = DriveSensors(
            rad_per_count=drives.rad_per_count,
            adc_max_count=[j.bridge.adc_max_count for j in drives.joints],
            calibration=calibration,
            noise_sigma_counts=config.sensors.bridge.noise_sigma_counts,
            velocity_cutoff_hz=config.sensors.velocity_cutoff_hz,
            control_period_s=self.plant.control_period_s,
            noise_rng=np.random.default_rng(noise_seq),
        )
        self.initial_q_rad = self._initial_pose()
        self._last: SensorReadings = self.reset()

    @classmethod
    def from_config(
        cls, config: BerthilConfig, control_period_s: float | None = None
    ) -> ArmSimulation:
        """Build from the whole config: model file, drive parameters, control rate.

        ``control_period_s`` defaults to ``1 / bus.control_rate_hz``.
        """
        drives = DriveSet.load(resolve(config.drives.params_path))
        period = 1.0 / config.bus.control_rate_hz if control_period_s is None else control_period_s
        return cls(config.emulator, drives, period, mjcf_path=resolve(config.model.mjcf_path))

    def _initial_pose(self) -> FloatArray:
        q = np.deg2rad(np.array(self.config.initial_position_deg, dtype=np.float64))
        lo, hi = self.plant.lower_limits_rad, self.plant.upper_limits_rad
        for i in range(self.n):
            if not lo[i] - _LIMIT_TOL_RAD <= q[i] <= hi[i] + _LIMIT_TOL_RAD:
                raise ConfigError(
                    "<emulator config>",
                    f"emulator.initial_position_deg[{i}]",
                    f"{self.config.initial_position_deg[i]!r}° is outside the joint limits"
                    f" of {self.joint_names[i]} [{math.degrees(lo[i]):.6g}°,"
                    f" {math.degrees(hi[i]):.6g}°]",
                )
        return q

    # ------------------------------------------------------------------ properties

    @property
    def n(self) -> int:
        """Number of joints (drives)."""
        return self.plant.n

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names, joint order."""
        return self.plant.joint_names

    @property
    def node_ids(self) -> tuple[int, ...]:
        """CANopen node id of each joint's drive, joint order."""
        return self.drives.node_ids

    @property
    def time_s(self) -> float:
        """Simulated time since reset [s]."""
        return self.plant.time_s

    @property
    def control_period_s(self) -> float:
        """One control period [s] (``substeps`` × ``timestep_s``)."""
        return self.plant.control_period_s

    @property
    def timestep_s(self) -> float:
        """Physics time step [s]."""
        return self.plant.timestep_s

    @property
    def calibration(self) -> BridgeCalibration:
        """The bridges' TRUE calibration (ground truth: not for the controller)."""
        return self.sensors.calibration

    @property
    def last_readings(self) -> SensorReadings:
        """The readings of the last period (or of the reset)."""
        return self._last

    # ------------------------------------------------------------------ run time

    def reset(
        self, q0_rad: npt.ArrayLike | None = None, v0_rad_per_s: npt.ArrayLike | None = None
    ) -> SensorReadings:
        """Restart at ``q0_rad`` [rad] (default: ``initial_position_deg``) and ``v0`` [rad/s].

        Time goes back to 0, the world to its scripted events, currents to zero, bridge
        faults are cleared; the calibration and the noise stream continue. Returns the
        readings at the new state (zero current).
        """
        q0 = self.initial_q_rad if q0_rad is None else q0_rad
        self.plant.reset(q0, v0_rad_per_s)
        plant = self.plant
        self.sensors.reset(plant.q_rad, plant.v_rad_per_s)
        self._last = self._sample()
        return self._last

    def step_period(
        self, current_ma: npt.ArrayLike, enabled: npt.ArrayLike | None = None
    ) -> SensorReadings:
        """Apply the current commands, advance one control period, read every sensor.

        Args:
            current_ma: commanded motor currents [mA], shape (n,), joint order.
            enabled: power stage on per drive, bool (n,); None: all on. A drive that is
                off (NMT stopped, fault, quick stop) applies no current.

        Returns:
            The drives' readings at the end of the period, protocol units.
        """
        self.plant.step_period(current_ma, enabled)
        self._last = self._sample()
        return self._last

    def _sample(self) -> SensorReadings:
        plant = self.plant
        return self.sensors.sample(
            plant.qpos_view_rad,
            plant.sensor_torque_n_m,
            plant.applied_current_ma,
            plant.current_limit_active,
        )

    def set_bridge_fault(self, joint: int, fault: BridgeFault | str) -> None:
        """Switch a bridge fault on joint index ``joint`` (0-based, joint order) on or off.

        ``fault`` is a :class:`BridgeFault` or its value (``"stuck"``, ``"saturated_high"``,
        ``"saturated_low"``, ``"none"``); it applies from the next reading.
        """
        try:
            mode = BridgeFault(fault)
        except ValueError as exc:
            allowed = ", ".join(repr(f.value) for f in BridgeFault)
            raise EmulatorError(f"unknown bridge fault {fault!r}; allowed: {allowed}") from exc
        self.sensors.set_bridge_fault(joint, mode)

    @property
    def bridge_faults(self) -> tuple[BridgeFault, ...]:
        """Each bridge's fault, joint order."""
        return self.sensors.bridge_faults

    def set_current_limit_ma(self, limit_ma: npt.ArrayLike) -> None:
        """Change the drives' current limits [mA], shape (n,)."""
        self.plant.set_current_limit_ma(limit_ma)

    def truth(self) -> GroundTruth:
        """What really happened over the last period (copies; for scoring, not control)."""
        plant = self.plant
        world_payload_kg = plant.payload_mass_kg - plant.plant_payload_mass_kg
        gravity = np.array(plant.mj_model.opt.gravity, dtype=np.float64)
        cal = self.sensors.calibration
        return GroundTruth(
            time_s=plant.time_s,
            q_rad=plant.q_rad,
            v_rad_per_s=plant.v_rad_per_s,
            qacc_rad_per_s2=plant.qacc_rad_per_s2,
            position_ee_in_base=plant.position_ee_in_base,
            velocity_ee_in_base=plant.velocity_ee_in_base,
            force_on_hand_in_base_n=plant.force_on_hand_in_base_n + world_payload_kg * gravity,
            payload_mass_kg=world_payload_kg,
            motor_torque_n_m=np.array(plant.motor_torque_n_m),
            sensor_torque_n_m=np.array(plant.sensor_torque_n_m),
            applied_current_ma=np.array(plant.applied_current_ma),
            current_limit_active=np.array(plant.current_limit_active),
            bridge_scale_counts_per_n_m=np.array(cal.scale_counts_per_n_m),
            bridge_offset_counts=np.array(cal.offset_counts),
            bridge_faults=tuple(f.value for f in self.sensors.bridge_faults),
            active_events=plant.active_event_labels,
            brake_engaged=np.array(plant.brake_engaged),
        )
