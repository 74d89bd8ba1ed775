"""What each emulated drive measures, in protocol units: encoder, velocity, torque bridge.

Pure numpy (no MuJoCo): the plant hands over the true joint angles and the true
transmitted torques, this module turns them into the integers a BERT II drive puts
in its feedback frame (field names as in :mod:`berthil.protocol.codec`):

* ``position_counts``: joint encoder, rounded to the nearest count and wrapped into the
  signed 18-bit field (``POSITION_BITS``), i.e. ±1 revolution.
* ``velocity_mrad_s``: the drive's own estimate: difference of (unwrapped) encoder counts
  over one control period, a first-order low-pass (exact discretisation,
  ``α = 1 − exp(−2π f_c T)``), rounded to mrad/s and saturated at ±8191 mrad/s
  (the 14-bit field; −8192 is not produced, so saturation is symmetric).
* ``bridge_counts``: strain-gauge bridge ADC,
  ``round(offset + scale · τ_sensor + noise)`` clamped to ±``adc_max_count``; a reading at
  or beyond the rail is flagged ``bridge_saturated``. ``scale`` and ``offset`` are the
  TRUE calibration of each bridge (:class:`BridgeCalibration`): drawn once from the seed
  around the data-sheet scale, unknown to the controller, which must calibrate them
  (the paper calibrates by hanging weights, section IV.A).
* ``current_ma``: the current the drive applies (after its limit and current loop).

Arrays are shape ``(n,)`` in joint order (model order = :class:`~berthil.drives.DriveSet`
order). Random numbers come from seeded :class:`numpy.random.Generator` objects only.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from berthil.config.emulator_schema import BridgeEmulationConfig
from berthil.emulator.errors import EmulatorError
from berthil.protocol.codec import POSITION_BITS, VELOCITY_MRAD_S_MAX

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_POSITION_HALF = 1 << (POSITION_BITS - 1)
_POSITION_MASK = (1 << POSITION_BITS) - 1
#: Saturation of the velocity estimate [mrad/s] (symmetric, the 14-bit field's maximum).
VELOCITY_LIMIT_MRAD_S: int = VELOCITY_MRAD_S_MAX
#: Rows of Gaussian noise drawn at once (the stream does not depend on this).
_NOISE_BLOCK = 1024


class BridgeFault(enum.Enum):
    """A run-time fault of one strain-gauge bridge (the bus layer maps it to EMCY 0x5000)."""

    NONE = "none"
    """Healthy."""
    STUCK = "stuck"
    """Holds the last reading it produced before the fault."""
    SATURATED_HIGH = "saturated_high"
    """Reads +adc_max_count (e.g. an open bridge arm)."""
    SATURATED_LOW = "saturated_low"
    """Reads −adc_max_count."""


_Arrays = tuple[IntArray, IntArray, IntArray, IntArray, BoolArray, BoolArray]


class SensorReadings:
    """One control period's feedback of all drives, in protocol units (all shape (n,)).

    Built once a period from plain lists (what the drives encode); the numpy arrays are
    made on first access, so the bus side, which encodes the lists, pays for no arrays.

    Attributes:
        position_counts: joint encoder [counts], signed 18-bit wrapped, int64.
        velocity_mrad_s: the drive's velocity estimate [mrad/s], within ±8191, int64.
        bridge_counts: torque bridge ADC reading [counts], within ±adc_max_count, int64.
        current_ma: applied motor current [mA], int64.
        current_limit_active: the command exceeded the current limit and was clamped.
        bridge_saturated: the bridge reading is at (or was clamped to) the ADC rail.
        lists: (position_counts, velocity_mrad_s, bridge_counts, current_ma,
            bridge_saturated) as lists of Python ints and bools, joint order; the same
            values as the arrays (do not modify them).
    """

    __slots__ = ("_arrays", "_limit", "lists")

    def __init__(
        self,
        lists: tuple[list[int], list[int], list[int], list[int], list[bool]],
        current_limit_active: list[bool],
    ) -> None:
        """From lists of Python ints and bools that the caller hands over (not copied):
        ``lists`` as the attribute, ``current_limit_active`` joint order."""
        self.lists = lists
        self._limit = current_limit_active
        self._arrays: _Arrays | None = None

    def _make_arrays(self) -> _Arrays:
        position, velocity, bridge, current, saturated = self.lists
        ints: IntArray = np.array(position + velocity + bridge + current, dtype=np.int64)
        flags: BoolArray = np.array(self._limit + saturated, dtype=np.bool_)
        ints.flags.writeable = False
        flags.flags.writeable = False
        n = len(position)
        self._arrays = (
            ints[:n],
            ints[n : 2 * n],
            ints[2 * n : 3 * n],
            ints[3 * n :],
            flags[:n],
            flags[n:],
        )
        return self._arrays

    @property
    def position_counts(self) -> IntArray:
        return (self._arrays or self._make_arrays())[0]

    @property
    def velocity_mrad_s(self) -> IntArray:
        return (self._arrays or self._make_arrays())[1]

    @property
    def bridge_counts(self) -> IntArray:
        return (self._arrays or self._make_arrays())[2]

    @property
    def current_ma(self) -> IntArray:
        return (self._arrays or self._make_arrays())[3]

    @property
    def current_limit_active(self) -> BoolArray:
        return (self._arrays or self._make_arrays())[4]

    @property
    def bridge_saturated(self) -> BoolArray:
        return (self._arrays or self._make_arrays())[5]

    def __repr__(self) -> str:
        p, v, b, c, s = self.lists
        return (
            f"SensorReadings(position_counts={p}, velocity_mrad_s={v}, bridge_counts={b},"
            f" current_ma={c}, current_limit_active={self._limit}, bridge_saturated={s})"
        )


@dataclass(frozen=True, slots=True)
class BridgeCalibration:
    """The TRUE linear calibration of the torque bridges: counts = offset + scale · τ.

    Attributes:
        scale_counts_per_n_m: shape (n,) [counts/(N·m)], positive.
        offset_counts: shape (n,) [counts], the reading at zero torque (before rounding).
    """

    scale_counts_per_n_m: FloatArray
    offset_counts: FloatArray

    def torque_n_m_to_counts(self, torque_n_m: npt.ArrayLike) -> FloatArray:
        """Noise-free, unrounded, unclamped reading for transmitted torques [counts]."""
        tau = np.asarray(torque_n_m, dtype=np.float64)
        out: FloatArray = self.offset_counts + self.scale_counts_per_n_m * tau
        return out

    def counts_to_torque_n_m(self, counts: npt.ArrayLike) -> FloatArray:
        """Torque [N·m] that produces the given readings (inverse of the above)."""
        c = np.asarray(counts, dtype=np.float64)
        out: FloatArray = (c - self.offset_counts) / self.scale_counts_per_n_m
        return out


def draw_bridge_calibration(
    config: BridgeEmulationConfig,
    nominal_counts_per_n_m: FloatArray,
    rng: np.random.Generator,
) -> BridgeCalibration:
    """The bridges' true calibration: fixed by the config, or drawn around the nominal.

    Scale: ``nominal · (1 + U(−f, f))`` with ``f = scale_spread_fraction``, unless
    ``scale_counts_per_n_m`` is given. Offset: ``U(−o, o)`` with
    ``o = offset_spread_counts``, unless ``offset_counts`` is given. Both draws are always
    made (in this order), so fixing one does not change the other.

    Args:
        config: ``emulator.sensors.bridge``.
        nominal_counts_per_n_m: data-sheet scales, shape (n,) [counts/(N·m)].
        rng: the calibration stream (seeded from ``emulator.seed``).
    """
    nominal = np.asarray(nominal_counts_per_n_m, dtype=np.float64)
    n = nominal.shape[0]
    f = config.scale_spread_fraction
    o = config.offset_spread_counts
    drawn_scale = nominal * (1.0 + rng.uniform(-f, f, size=n))
    drawn_offset = np.asarray(rng.uniform(-o, o, size=n), dtype=np.float64)
    scale = _fixed_or(config.scale_counts_per_n_m, drawn_scale, "scale_counts_per_n_m")
    offset = _fixed_or(config.offset_counts, drawn_offset, "offset_counts")
    return BridgeCalibration(scale_counts_per_n_m=scale, offset_counts=offset)


def _fixed_or(fixed: Sequence[float] | None, drawn: FloatArray, name: str) -> FloatArray:
    if fixed is None:
        return drawn
    if len(fixed) != drawn.shape[0]:
        raise EmulatorError(
            f"emulator.sensors.bridge.{name} has {len(fixed)} values for {drawn.shape[0]} joints"
        )
    return np.array(fixed, dtype=np.float64)


def wrap_position_counts(counts: npt.ArrayLike) -> IntArray:
    """Wrap integer encoder counts into the signed ``POSITION_BITS`` field (two's complement)."""
    c = np.asarray(counts, dtype=np.int64)
    return ((c + _POSITION_HALF) & _POSITION_MASK) - _POSITION_HALF


def lowpass_alpha(cutoff_hz: float | None, period_s: float) -> float:
    """Gain of the exact first-order low-pass step ``y += α (x − y)`` (1.0: no filter)."""
    if cutoff_hz is None:
        return 1.0
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period_s)


class DriveSensors:
    """Encoder, velocity estimator and torque bridge of every drive, sampled once a period.

    Args:
        rad_per_count: encoder resolution at the joint, shape (n,) [rad/count].
        adc_max_count: largest positive bridge reading per joint, shape (n,) [counts].
        calibration: the bridges' true calibration.
        noise_sigma_counts: standard deviation of the Gaussian ADC noise [counts].
        velocity_cutoff_hz: cutoff of the velocity low-pass [Hz]; None: no filter.
        control_period_s: the sampling period [s].
        noise_rng: the noise stream (seeded).
    """

    def __init__(
        self,
        *,
        rad_per_count: FloatArray,
        adc_max_count: npt.ArrayLike,
        calibration: BridgeCalibration,
        noise_sigma_counts: float,
        velocity_cutoff_hz: float | None,
        control_period_s: float,
        noise_rng: np.random.Generator,
    ) -> None:
        if control_period_s <= 0.0:
            raise EmulatorError(f"control period must be positive, got {control_period_s!r} s")
        counts_per_rad = 1.0 / np.asarray(rad_per_count, dtype=np.float64)
        self.n = int(counts_per_rad.shape[0])
        adc_max = np.asarray(adc_max_count, dtype=np.int64).reshape(self.n)
        self._calibration = calibration
        self.noise_sigma_counts = float(noise_sigma_counts)
        self.control_period_s = float(control_period_s)
        self.velocity_alpha = lowpass_alpha(velocity_cutoff_hz, control_period_s)
        # The per-period work runs on Python floats: for n = 4 that is cheaper than numpy.
        self._counts_per_rad: list[float] = counts_per_rad.tolist()
        # velocity of one count of difference per period [mrad/s per count]
        self._mrad_s_per_count: list[float] = (
            1000.0 / (counts_per_rad * control_period_s)
        ).tolist()
        self._adc_max: list[int] = adc_max.tolist()
        self._scale: list[float] = np.asarray(calibration.scale_counts_per_n_m, float).tolist()
        self._offset: list[float] = np.asarray(calibration.offset_counts, float).tolist()
        self._rng = noise_rng
        self._noise: list[list[float]] = []
        self._noise_row = 0
        self._zero_noise = [0.0] * self.n
        self._faults: list[BridgeFault] = [BridgeFault.NONE] * self.n
        self._prev_counts: list[int] = [0] * self.n
        self._velocity_mrad_s: list[float] = [0.0] * self.n
        self._last_bridge: list[int] = [round(o) for o in self._offset]
        self._joint_constants = list(
            zip(
                self._counts_per_rad,
                self._mrad_s_per_count,
                self._scale,
                self._offset,
                self._adc_max,
                strict=True,
            )
        )

    @property
    def calibration(self) -> BridgeCalibration:
        """The bridges' TRUE calibration (fixed for the life of this object)."""
        return self._calibration

    # ------------------------------------------------------------------ state

    def reset(self, q_rad: npt.ArrayLike, v_rad_per_s: npt.ArrayLike) -> None:
        """Start the estimators at a known state (as if the drive had been running).

        The velocity filter starts at the true velocity and the previous encoder
        reading is that of ``q_rad``; faults are cleared.
        """
        q = np.asarray(q_rad, dtype=np.float64).reshape(self.n).tolist()
        v = np.asarray(v_rad_per_s, dtype=np.float64).reshape(self.n).tolist()
        self._prev_counts = [round(qj * c) for qj, c in zip(q, self._counts_per_rad, strict=True)]
        self._velocity_mrad_s = [vj * 1000.0 for vj in v]
        self._faults = [BridgeFault.NONE] * self.n

    def set_bridge_fault(self, joint: int, fault: BridgeFault) -> None:
        """Switch a bridge fault on (or off with ``BridgeFault.NONE``) from the next sample."""
        if not 0 <= joint < self.n:
            raise EmulatorError(f"no joint index {joint}: the arm has joints 0..{self.n - 1}")
        if not isinstance(fault, BridgeFault):
            raise EmulatorError(f"fault must be a BridgeFault, got {fault!r}")
        self._faults[joint] = fault

    @property
    def bridge_faults(self) -> tuple[BridgeFault, ...]:
        """The fault of each bridge, joint order."""
        return tuple(self._faults)

    # ------------------------------------------------------------------ sampling

    def _next_noise(self) -> list[float]:
        if self.noise_sigma_counts == 0.0:
            return self._zero_noise
        if self._noise_row >= len(self._noise):
            block = self._rng.standard_normal((_NOISE_BLOCK, self.n))
            block *= self.noise_sigma_counts
            self._noise = block.tolist()
            self._noise_row = 0
        row = self._noise[self._noise_row]
        self._noise_row += 1
        return row

    def sample(
        self,
        q_rad: FloatArray,
        sensor_torque_n_m: FloatArray,
        current_ma: FloatArray,
        current_limit_active: BoolArray,
    ) -> SensorReadings:
        """Read every sensor once; advances the velocity filter and the noise stream.

        Args:
            q_rad: true joint angles at the sampling instant, shape (n,) [rad].
            sensor_torque_n_m: true torque transmitted through each bridge, shape (n,) [N·m].
            current_ma: applied motor current, shape (n,) [mA].
            current_limit_active: the drives' limit flags, shape (n,), copied.
        """
        q = q_rad.tolist()
        tau = sensor_torque_n_m.tolist()
        noise = self._next_noise()
        prev = self._prev_counts
        vel_f = self._velocity_mrad_s
        alpha = self.velocity_alpha
        vmax = VELOCITY_LIMIT_MRAD_S
        half = _POSITION_HALF
        mask = _POSITION_MASK
        faults = self._faults
        healthy = BridgeFault.NONE
        position = []
        velocity = []
        bridge = []
        saturated = []
        for j, (cpr, mrad_per_count, scale, offset, amax) in enumerate(self._joint_constants):
            # encoder: nearest count, then the signed 18-bit field
            c = round(q[j] * cpr)
            position.append(((c + half) & mask) - half)
            # velocity: count difference over the period, low-pass, mrad/s, saturated
            v = vel_f[j]
            v += alpha * ((c - prev[j]) * mrad_per_count - v)
            vel_f[j] = v
            prev[j] = c
            r = round(v)
            velocity.append(vmax if r > vmax else (-vmax if r < -vmax else r))
            # bridge: offset + scale·τ + noise, rounded, clamped to the ADC range
            fault = faults[j]
            if fault is healthy:
                b = round(offset + scale * tau[j] + noise[j])
            elif fault is BridgeFault.STUCK:
                b = self._last_bridge[j]
            elif fault is BridgeFault.SATURATED_HIGH:
                b = amax
            else:
                b = -amax
            if b >= amax:
                b = amax
                saturated.append(True)
            elif b <= -amax:
                b = -amax
                saturated.append(True)
            else:
                saturated.append(False)
            bridge.append(b)
        self._last_bridge = bridge
        # round half to even, as np.rint
        current = [round(c) for c in current_ma.tolist()]
        return SensorReadings(
            (position, velocity, bridge, current, saturated), current_limit_active.tolist()
        )
