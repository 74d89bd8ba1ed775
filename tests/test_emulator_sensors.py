"""The drives' sensors: encoder quantisation and wrap, the velocity estimate, the bridge
(true calibration, noise, saturation, faults), seeded draws, and the at-rest readings
of the whole emulator against MuJoCo's and pinocchio's gravity torque."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given
from hypothesis import strategies as st

from berthil.config import load_config
from berthil.config.emulator_schema import BridgeEmulationConfig
from berthil.emulator import ArmSimulation, BridgeFault, EmulatorError, SensorReadings
from berthil.emulator.sensors import (
    BridgeCalibration,
    DriveSensors,
    draw_bridge_calibration,
    wrap_position_counts,
)
from berthil.errors import ConfigError
from berthil.model import ArmModel
from berthil.paths import ARM_MODEL_PATH

FloatArray = npt.NDArray[np.float64]
SEED = 20240613
COUNTS_PER_REV = 131072
RAD_PER_COUNT = 2.0 * math.pi / COUNTS_PER_REV
PERIOD_S = 0.001
ADC_MAX = 32767
N = 4


def bridge_config(*overrides: str) -> BridgeEmulationConfig:
    return load_config(overrides=list(overrides)).emulator.sensors.bridge


def sensors(
    *,
    cutoff_hz: float | None = None,
    sigma: float = 0.0,
    scale: float = 1000.0,
    offset: float = 0.0,
    period_s: float = PERIOD_S,
    seed: int = SEED,
) -> DriveSensors:
    s = DriveSensors(
        rad_per_count=np.full(N, RAD_PER_COUNT),
        adc_max_count=np.full(N, ADC_MAX),
        calibration=BridgeCalibration(np.full(N, scale), np.full(N, offset)),
        noise_sigma_counts=sigma,
        velocity_cutoff_hz=cutoff_hz,
        control_period_s=period_s,
        noise_rng=np.random.default_rng(seed),
    )
    s.reset(np.zeros(N), np.zeros(N))
    return s


def read(s: DriveSensors, q: npt.ArrayLike, tau: npt.ArrayLike = (0.0,) * N) -> SensorReadings:
    return s.sample(np.asarray(q, float), np.asarray(tau, float), np.zeros(N), np.zeros(N, bool))


def make(*overrides: str) -> ArmSimulation:
    return ArmSimulation.from_config(load_config(overrides=list(overrides)), PERIOD_S)


# ---------------------------------------------------------------------- encoder


def test_encoder_rounds_to_the_nearest_count() -> None:
    s = sensors()
    n = np.array([0, 17, -17, 1000])
    np.testing.assert_array_equal(read(s, (n + 0.4) * RAD_PER_COUNT).position_counts, n)
    np.testing.assert_array_equal(read(s, (n + 0.6) * RAD_PER_COUNT).position_counts, n + 1)
    np.testing.assert_array_equal(read(s, (n - 0.6) * RAD_PER_COUNT).position_counts, n - 1)


def test_encoder_wraps_in_the_signed_18_bit_field() -> None:
    s = sensors()
    q = np.array([math.pi, -math.pi, 2.0 * math.pi * (1.0 + 1e-3), -2.0 * math.pi - 1e-3])
    counts = read(s, q).position_counts
    # +π is +65536 (inside the field), one revolution is 2^17 = half the field
    assert counts[0] == 65536 and counts[1] == -65536
    unwrapped = round(2.0 * math.pi * (1.0 + 1e-3) / RAD_PER_COUNT)
    assert counts[2] == unwrapped - 2**18  # past +1 rev: wrapped to the negative side
    assert counts[3] == round((-2.0 * math.pi - 1e-3) / RAD_PER_COUNT) + 2**18


@given(st.integers(min_value=-(2**40), max_value=2**40))
def test_wrap_is_modulo_2_to_the_18_into_the_signed_range(c: int) -> None:
    w = int(wrap_position_counts([c])[0])
    assert -(2**17) <= w <= 2**17 - 1
    assert (w - c) % 2**18 == 0


# ---------------------------------------------------------------------- velocity


def test_velocity_without_filter_is_the_count_difference_per_period_in_mrad_s() -> None:
    s = sensors(cutoff_hz=None)
    q = 0.0
    for dq_counts in (3, 3, -7, 0, 150):
        q += dq_counts * RAD_PER_COUNT
        v = read(s, np.full(N, q)).velocity_mrad_s
        assert v[0] == round(dq_counts * RAD_PER_COUNT / PERIOD_S * 1000.0)


def test_velocity_low_pass_smooths_quantisation_and_has_the_configured_cutoff() -> None:
    cutoff_hz = 10.0
    s = sensors(cutoff_hz=cutoff_hz)
    raw = sensors(cutoff_hz=None)
    v_true = 0.1  # rad/s = 2.09 counts per period: raw estimate jumps 96 / 144 mrad/s
    filtered, unfiltered = [], []
    for k in range(1, 400):
        q = np.full(N, v_true * k * PERIOD_S)
        filtered.append(read(s, q).velocity_mrad_s[0])
        unfiltered.append(read(raw, q).velocity_mrad_s[0])
    assert set(unfiltered[10:]) <= {0, 48, 96, 144}
    assert abs(np.mean(filtered[200:]) - 100.0) < 1.5
    assert np.std(filtered[200:]) < 0.25 * np.std(unfiltered[200:])
    # step response: 63 % of the final value after 1 / (2π f_c)
    tau_periods = 1.0 / (2.0 * math.pi * cutoff_hz) / PERIOD_S  # 15.9 periods
    s2 = sensors(cutoff_hz=cutoff_hz)
    steps = [
        read(s2, np.full(N, 100.0 * k * RAD_PER_COUNT)).velocity_mrad_s[0] for k in range(1, 40)
    ]
    final = 100.0 * RAD_PER_COUNT / PERIOD_S * 1000.0  # 4793.7 mrad/s
    first = 1 + int(np.argmax(np.array(steps) >= (1.0 - math.exp(-1.0)) * final))
    assert abs(first - tau_periods) <= 1.0


def test_velocity_saturates_at_the_14_bit_field() -> None:
    s = sensors(cutoff_hz=None)
    v = read(s, np.array([0.02, -0.02, 0.0081, -0.0082])).velocity_mrad_s
    np.testing.assert_array_equal(v[:2], [8191, -8191])  # 20 rad/s
    assert v[2] == round(round(0.0081 / RAD_PER_COUNT) * RAD_PER_COUNT / PERIOD_S * 1e3)
    assert v[3] == -8191


# ---------------------------------------------------------------------- bridge


def test_bridge_reading_is_offset_plus_scale_times_torque_rounded_and_clamped() -> None:
    s = sensors(scale=1000.0, offset=-250.0)
    r = read(s, np.zeros(N), [1.2344, -3.0, 40.0, -40.0])
    np.testing.assert_array_equal(r.bridge_counts, [984, -3250, ADC_MAX, -ADC_MAX])
    np.testing.assert_array_equal(r.bridge_saturated, [False, False, True, True])
    r = read(s, np.zeros(N), [(ADC_MAX + 250 - 1) / 1000.0, 0.0, 0.0, 0.0])
    assert r.bridge_counts[0] == ADC_MAX - 1 and not r.bridge_saturated[0]


def test_bridge_noise_has_the_configured_sigma_and_is_seeded() -> None:
    sigma = 3.0
    a, b, c = sensors(sigma=sigma), sensors(sigma=sigma), sensors(sigma=sigma, seed=SEED + 1)
    ra = np.array([read(a, np.zeros(N)).bridge_counts for _ in range(3000)], dtype=float)
    rb = np.array([read(b, np.zeros(N)).bridge_counts for _ in range(3000)], dtype=float)
    rc = np.array([read(c, np.zeros(N)).bridge_counts for _ in range(10)], dtype=float)
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(ra[:10], rc)
    # std of round(N(0, σ²)) is sqrt(σ² + 1/12)
    assert np.std(ra) == pytest.approx(math.sqrt(sigma**2 + 1.0 / 12.0), rel=0.04)
    assert abs(np.mean(ra)) < 0.1


def test_bridge_faults_stuck_and_saturated_can_be_switched_at_run_time() -> None:
    s = sensors(scale=1000.0)
    assert read(s, np.zeros(N), [1.0, 1.0, 1.0, 1.0]).bridge_counts.tolist() == [1000] * 4
    s.set_bridge_fault(0, BridgeFault.STUCK)
    s.set_bridge_fault(1, BridgeFault.SATURATED_HIGH)
    s.set_bridge_fault(2, BridgeFault.SATURATED_LOW)
    for tau in (2.0, -5.0):
        r = read(s, np.zeros(N), [tau] * 4)
        np.testing.assert_array_equal(r.bridge_counts, [1000, ADC_MAX, -ADC_MAX, tau * 1000])
        np.testing.assert_array_equal(r.bridge_saturated, [False, True, True, False])
    assert s.bridge_faults[:3] == (
        BridgeFault.STUCK,
        BridgeFault.SATURATED_HIGH,
        BridgeFault.SATURATED_LOW,
    )
    s.set_bridge_fault(0, BridgeFault.NONE)
    assert read(s, np.zeros(N), [0.5] * 4).bridge_counts[0] == 500
    with pytest.raises(EmulatorError):
        s.set_bridge_fault(4, BridgeFault.STUCK)


def test_emulator_bridge_faults_by_name_and_reset_clears_them() -> None:
    em = make()
    before = em.step_period(np.zeros(4)).bridge_counts
    em.set_bridge_fault(3, "stuck")
    em.set_bridge_fault(1, "saturated_high")
    held = [em.step_period(np.full(4, 2500.0)).bridge_counts for _ in range(5)]
    assert all(h[3] == before[3] for h in held)
    assert all(h[1] == ADC_MAX for h in held)
    assert em.truth().bridge_faults == ("none", "saturated_high", "none", "stuck")
    em.reset()
    assert em.bridge_faults == (BridgeFault.NONE,) * 4
    with pytest.raises(EmulatorError, match="unknown bridge fault"):
        em.set_bridge_fault(0, "open")


# ---------------------------------------------------------------------- true calibration


def test_true_calibration_is_drawn_from_the_seed_within_the_spread() -> None:
    nominal = np.array([655.36, 655.36, 1310.72, 1310.72])
    cfg = bridge_config()
    a = draw_bridge_calibration(cfg, nominal, np.random.default_rng(1))
    b = draw_bridge_calibration(cfg, nominal, np.random.default_rng(1))
    c = draw_bridge_calibration(cfg, nominal, np.random.default_rng(2))
    np.testing.assert_array_equal(a.scale_counts_per_n_m, b.scale_counts_per_n_m)
    np.testing.assert_array_equal(a.offset_counts, b.offset_counts)
    assert not np.allclose(a.scale_counts_per_n_m, c.scale_counts_per_n_m)
    assert np.all(np.abs(a.scale_counts_per_n_m / nominal - 1.0) <= cfg.scale_spread_fraction)
    assert np.all(np.abs(a.offset_counts) <= cfg.offset_spread_counts)
    assert not np.allclose(a.scale_counts_per_n_m, nominal)  # they do differ from nominal


def test_emulator_seed_sets_the_calibration_and_config_can_fix_it() -> None:
    a, b, c = make("emulator.seed=3"), make("emulator.seed=3"), make("emulator.seed=4")
    np.testing.assert_array_equal(
        a.calibration.scale_counts_per_n_m, b.calibration.scale_counts_per_n_m
    )
    assert not np.allclose(a.calibration.scale_counts_per_n_m, c.calibration.scale_counts_per_n_m)
    assert not np.allclose(a.calibration.offset_counts, c.calibration.offset_counts)
    ra = [a.step_period(np.full(4, 100.0)).bridge_counts.tolist() for _ in range(20)]
    rb = [b.step_period(np.full(4, 100.0)).bridge_counts.tolist() for _ in range(20)]
    assert ra == rb
    # changing the noise level leaves the calibration alone (separate streams)
    d = make("emulator.seed=3", "emulator.sensors.bridge.noise_sigma_counts=9")
    np.testing.assert_array_equal(a.calibration.offset_counts, d.calibration.offset_counts)
    fixed = make(
        "emulator.sensors.bridge.scale_counts_per_n_m=[600, 610, 1300, 1310]",
        "emulator.sensors.bridge.offset_counts=[10, -20, 30, -40]",
    )
    np.testing.assert_array_equal(fixed.calibration.scale_counts_per_n_m, [600, 610, 1300, 1310])
    np.testing.assert_array_equal(fixed.truth().bridge_offset_counts, [10, -20, 30, -40])


@pytest.mark.parametrize(
    ("override", "key_path", "fragment"),
    [
        (
            "emulator.sensors.bridge.scale_spread_fraction=0.7",
            "emulator.sensors.bridge.scale_spread_fraction",
            "<= 0.5",
        ),
        (
            "emulator.sensors.bridge.scale_counts_per_n_m=[600, 600]",
            "emulator.sensors.bridge.scale_counts_per_n_m",
            "exactly 4",
        ),
        (
            "emulator.sensors.bridge.scale_counts_per_n_m=[600, -1, 600, 600]",
            "emulator.sensors.bridge.scale_counts_per_n_m[1]",
            "> 0.0",
        ),
        (
            "emulator.sensors.bridge.noise_sigma_counts=-1",
            "emulator.sensors.bridge.noise_sigma_counts",
            ">= 0.0",
        ),
        ("emulator.sensors.velocity_cutoff_hz=0", "emulator.sensors.velocity_cutoff_hz", "> 0.0"),
        ("emulator.seed=-1", "emulator.seed", ">= 0"),
    ],
)
def test_bad_sensor_config_is_refused_naming_the_key(
    override: str, key_path: str, fragment: str
) -> None:
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=[override])
    assert ei.value.key_path == key_path
    assert fragment in str(ei.value)


# ---------------------------------------------------------------------- at rest, whole emulator


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf(ARM_MODEL_PATH)


def mujoco_gravity(q: FloatArray) -> FloatArray:
    m = mujoco.MjModel.from_xml_path(str(ARM_MODEL_PATH))
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    return np.array(d.qfrc_bias)


def test_at_rest_the_bridges_read_the_gravity_torque_in_20_random_poses(arm: ArmModel) -> None:
    """Honest rest: the gravity-compensating current (pinocchio) holds the arm still
    (no friction to hide an error), and the counts, converted back with the TRUE
    calibration, equal MuJoCo's gravity torque of the nominal file within the noise."""
    sigma = 2.0
    em = make(
        "emulator.drive.coulomb_friction_n_m=[0, 0, 0, 0]",
        f"emulator.sensors.bridge.noise_sigma_counts={sigma}",
    )
    cal = em.calibration
    k = em.drives.torque_per_current_n_m_per_ma
    tol = (4.0 * sigma + 0.5) / cal.scale_counts_per_n_m  # noise + rounding, [N·m]
    rng = np.random.default_rng(SEED)
    worst = 0.0
    for q in rng.uniform(arm.lower_limits_rad, arm.upper_limits_rad, (20, 4)):
        em.reset(q)
        g = mujoco_gravity(q)
        for _ in range(20):
            r = em.step_period(arm.gravity(q) / k)
        truth = em.truth()
        np.testing.assert_allclose(truth.q_rad, q, atol=1e-9)  # still: physics G == model G
        assert not r.current_limit_active.any() and not r.bridge_saturated.any()
        err = cal.counts_to_torque_n_m(r.bridge_counts) - g
        assert np.all(np.abs(err) <= tol), (q, err, tol)
        np.testing.assert_allclose(truth.sensor_torque_n_m, g, atol=1e-9)
        worst = max(worst, float(np.max(np.abs(err))))
    assert worst > 0.0  # the noise is really there


def test_at_rest_with_a_nonzero_offset_the_raw_counts_are_not_the_torque() -> None:
    em = make(
        "emulator.sensors.bridge.offset_counts=[500, 500, 500, 500]",
        "emulator.sensors.bridge.noise_sigma_counts=0",
    )
    em.reset(np.zeros(4))  # hanging straight down: no gravity torque
    r = em.step_period(np.zeros(4))
    np.testing.assert_array_equal(r.bridge_counts, [500, 500, 500, 500])


def test_readings_lists_and_arrays_are_the_same_values_and_the_arrays_are_read_only() -> None:
    em = make("emulator.sensors.bridge.offset_counts=[500, -300, 20, 7]")
    em.reset(np.radians([10.0, 20.0, -30.0, -40.0]))
    r = em.step_period(np.array([1200.4, -800.6, 3500.0, 0.5]))
    position, velocity, bridge, current, saturated = r.lists
    assert position == r.position_counts.tolist() and velocity == r.velocity_mrad_s.tolist()
    assert bridge == r.bridge_counts.tolist() and current == r.current_ma.tolist()
    assert saturated == r.bridge_saturated.tolist()
    assert current[2] == 3000 and r.current_limit_active.tolist() == [False, False, True, False]
    assert all(type(v) is int for v in position + velocity + bridge + current)
    # what the drives encode cannot be changed through the arrays a caller reads
    with pytest.raises(ValueError, match="read-only"):
        r.bridge_counts[0] = 0
