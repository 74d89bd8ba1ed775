"""The bus-load model against a table of reference values and a hand computation."""

from __future__ import annotations

import pytest

from berthil.errors import BusLoadError
from berthil.protocol import busload
from berthil.protocol.busload import check, compute_bus_load


def test_frame_bits_formula() -> None:
    # 47 + 8n without stuffing; worst case adds floor((34 + 8n - 1) / 4).
    assert [busload.frame_bits(n) for n in range(9)] == [47, 55, 63, 71, 79, 87, 95, 103, 111]
    assert [busload.stuff_bits_worst(n) for n in range(9)] == [8, 10, 12, 14, 16, 18, 20, 22, 24]
    assert busload.frame_bits_worst(8) == 135
    for n in range(9):
        extra = busload.frame_bits_worst(n) / busload.frame_bits(n) - 1
        assert 0.15 < extra < 0.23  # "up to about 20% more" worst-case stuffing
    for bad in (-1, 9, 2.0):
        with pytest.raises(ValueError):
            busload.frame_bits(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("command_bytes", "feedback_bytes", "feedback_frames", "bits"),
    [(4, 8, 4, 807), (2, 6, 4, 679), (8, 8, 8, 1379)],
)
def test_facts_table_rows(
    command_bytes: int, feedback_bytes: int, feedback_frames: int, bits: int
) -> None:
    per_cycle = (
        busload.frame_bits(0)
        + 4 * busload.frame_bits(command_bytes)
        + feedback_frames * busload.frame_bits(feedback_bytes)
    )
    assert per_cycle == bits


def test_facts_table_load_range_at_500_hz_and_1_khz() -> None:
    # SYNC + 4 x 4 B + 4 x 8 B: 40-49% at 500 Hz, 81-97% at 1 kHz, max ~1.2 kHz.
    nominal = busload.frame_bits(0) + 4 * busload.frame_bits(4) + 4 * busload.frame_bits(8)
    worst = (
        busload.frame_bits_worst(0)
        + 4 * busload.frame_bits_worst(4)
        + 4 * busload.frame_bits_worst(8)
    )
    assert (nominal, worst) == (807, 975)
    assert nominal * 500 / 1e6 >= 0.40 and worst * 500 / 1e6 <= 0.49
    assert nominal * 1000 / 1e6 >= 0.80 and worst * 1000 / 1e6 <= 0.98
    assert 1e6 / nominal == pytest.approx(1239, abs=1)


def hand_computed(rate_hz: float) -> tuple[float, float]:
    """Bits per cycle written out by hand: SYNC, 4 commands, 4 TPDO1, 4/50 TPDO2, heartbeats."""
    heartbeats_per_cycle = 4 / (0.100 * rate_hz)  # 4 drives, every 100 ms
    nominal = 47 + 4 * 79 + 4 * 111 + (4 / 50) * 95 + heartbeats_per_cycle * 55
    worst = 55 + 4 * 95 + 4 * 135 + (4 / 50) * 115 + heartbeats_per_cycle * 65
    return nominal, worst


def test_default_cycle_at_500_hz_is_just_under_the_warning() -> None:
    report = compute_bus_load()
    nominal, worst = hand_computed(500.0)
    assert (nominal, worst) == pytest.approx((819.0, 989.4))
    assert report.bits_per_cycle_nominal == pytest.approx(nominal)
    assert report.bits_per_cycle_worst == pytest.approx(worst)
    assert report.load_nominal == pytest.approx(0.4095)
    assert report.load_worst == pytest.approx(0.4947)
    assert 0.49 <= report.load_worst < 0.50
    assert check(report) == []


def test_default_cycle_at_1_khz_is_refused_with_the_arithmetic() -> None:
    report = compute_bus_load(control_rate_hz=1000.0)
    nominal, worst = hand_computed(1000.0)
    assert report.bits_per_cycle_worst == pytest.approx(worst) == pytest.approx(986.8)
    assert report.load_nominal == pytest.approx(nominal * 1000 / 1e6) == pytest.approx(0.8168)
    assert report.load_worst == pytest.approx(0.9868)
    with pytest.raises(BusLoadError) as info:
        check(report)
    message = str(info.value)
    assert "98.7%" in message
    assert "986.8" in message  # bits per cycle
    assert "986,800" in message  # bits per second
    assert "TPDO1 feedback fast" in message
    warnings = check(report, accept_overload=True)
    assert len(warnings) == 1 and "accept" in warnings[0]


def test_warning_band() -> None:
    report = compute_bus_load(control_rate_hz=600.0)
    assert 0.50 < report.load_worst < 0.80
    (warning,) = check(report)
    assert "above 50%" in warning
    assert check(report, warn_above=0.7) == []
    with pytest.raises(BusLoadError):
        check(report, warn_above=0.3, refuse_above=0.5)


def test_nominal_over_100_percent_is_flagged_even_when_accepted() -> None:
    report = compute_bus_load(control_rate_hz=2000.0)
    assert report.load_nominal > 1.0
    warnings = check(report, accept_overload=True)
    assert any("exceeds the bit rate" in w for w in warnings)


def test_report_shows_each_line() -> None:
    text = compute_bus_load().report()
    for expected in (
        "1,000,000 bit/s",
        "500 Hz",
        "SYNC",
        "RPDO1 command",
        "TPDO2 feedback slow",
        "4 / 50 = 0.08",
        "heartbeat",
        "819.0",
        "989.4",
        "409,500",
        "494,700",
        "40.95%",
        "49.47%",
        "47 + 8n",
    ):
        assert expected in text, expected


def test_options() -> None:
    base = compute_bus_load()
    with_master = compute_bus_load(master_heartbeat=True)
    assert with_master.bits_per_cycle_worst - base.bits_per_cycle_worst == pytest.approx(65 / 50)
    no_heartbeat = compute_bus_load(heartbeat_period_s=None)
    assert no_heartbeat.bits_per_cycle_nominal == pytest.approx(819.0 - 4.4)
    assert "heartbeats off" in no_heartbeat.report()
    half = compute_bus_load(bit_rate_bps=500_000)
    assert half.load_worst == pytest.approx(2 * base.load_worst)
    two = compute_bus_load(n_drives=2, tpdo2_every_n_sync=10)
    assert two.bits_per_cycle_nominal == pytest.approx(47 + 2 * 79 + 2 * 111 + 0.2 * 95 + 2.2)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_drives": 0},
        {"control_rate_hz": 0.0},
        {"control_rate_hz": float("nan")},
        {"bit_rate_bps": -1.0},
        {"tpdo2_every_n_sync": 0},
        {"tpdo2_every_n_sync": 241},
        {"heartbeat_period_s": 0.0},
    ],
)
def test_bad_arguments(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        compute_bus_load(**kwargs)  # type: ignore[arg-type]


def test_check_thresholds_validated() -> None:
    with pytest.raises(ValueError):
        check(compute_bus_load(), warn_above=0.9, refuse_above=0.8)
