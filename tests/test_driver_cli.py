"""``berthil bus load|info`` run as a user would run them."""

from __future__ import annotations

import subprocess
import sys

import pytest


def berthil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "berthil", *args], capture_output=True, text=True, timeout=120
    )


def test_bus_load_default_prints_the_arithmetic_and_passes() -> None:
    res = berthil("bus", "load")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    for line in ("SYNC", "RPDO1 command", "TPDO1 feedback fast", "TPDO2 feedback slow"):
        assert line in out
    assert "4 / 50 = 0.08" in out  # TPDO2 every 50 SYNCs
    assert "409,500" in out and "40.95%" in out and "49.47%" in out
    assert "warning" not in out


def test_bus_load_at_1_khz_is_refused_with_the_arithmetic() -> None:
    res = berthil("bus", "load", "--set", "bus.control_rate_hz=1000")
    assert res.returncode == 2
    assert "98.7% exceeds the limit of 80%" in res.stderr
    assert "816,800" in res.stderr and "81.68%" in res.stderr  # the arithmetic, not just a no
    assert res.stdout == ""


def test_bus_load_overload_accepted_on_request_warns() -> None:
    res = berthil(
        "bus", "load", "--set", "bus.control_rate_hz=1000", "--set", "bus.accept_overload=true"
    )
    assert res.returncode == 0, res.stderr
    assert "warning: worst-case bus load 98.7%" in res.stdout


@pytest.mark.parametrize(("rate", "warns"), [("500", False), ("600", True)])
def test_bus_load_warns_above_half_the_bit_rate(rate: str, warns: bool) -> None:
    res = berthil("bus", "load", "--set", f"bus.control_rate_hz={rate}")
    assert res.returncode == 0, res.stderr
    assert ("warning: worst-case bus load" in res.stdout) is warns


def test_bus_info_shows_resolved_bus_nodes_and_cob_ids() -> None:
    res = berthil("bus", "info", "--set", "bus.node_ids=[1, 2, 3, 4]")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "interface  virtual" in out and "channel    berthil" in out
    assert "1,000,000 bit/s" in out and "500 Hz = 2 ms" in out
    row = next(line for line in out.splitlines() if "humeral_rotation" in line)
    assert row.split() == [
        "3",
        "humeral_rotation",
        "0x083",
        "0x183",
        "0x203",
        "0x283",
        "0x583",
        "0x603",
        "0x703",
    ]
    assert "NMT 0x000" in out and "SYNC 0x080" in out
