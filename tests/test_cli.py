"""The ``berthil`` command line, run as a user would run it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from berthil.cli.main import main
from berthil.model import ArmModel


def berthil(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "berthil", *args], capture_output=True, text=True, timeout=120
    )


def test_help_lists_the_subcommands() -> None:
    res = berthil("--help")
    assert res.returncode == 0
    assert "model" in res.stdout and "config" in res.stdout


def test_model_info_prints_joints_limits_masses_and_neutral_gravity() -> None:
    res = berthil("model", "info")
    assert res.returncode == 0, res.stderr
    out = res.stdout
    arm = ArmModel.from_mjcf()
    g = arm.gravity(arm.neutral_pose_rad)
    for name in ("shoulder_flexion", "shoulder_abduction", "humeral_rotation", "elbow_flexion"):
        assert name in out
    for value in g:
        assert f"{value:+.4f}" in out
    assert "-45.00" in out and "90.00" in out  # limits in degrees
    assert f"{sum(arm.link_masses_kg.values()):.3f}" in out
    assert np.all(np.isfinite(g))


def test_bad_override_exits_2_with_key_path() -> None:
    res = berthil("config", "check", "--set", "controller.reference.stiffness_n_per_m[1]=-5")
    assert res.returncode == 2
    assert "controller.reference.stiffness_n_per_m[1]" in res.stderr
    assert "out of range" in res.stderr


def test_config_show_applies_override() -> None:
    res = berthil("config", "show", "--set", "bus.control_rate_hz=250")
    assert res.returncode == 0
    assert "control_rate_hz: 250.0" in res.stdout


def test_config_check_gives_the_bus_load_verdict(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check"]) == 0
    assert "bus load: 49.5% worst case" in capsys.readouterr().out
    # 1 kHz is refused by `bus load` and the drive client: `config check` must not say OK.
    assert main(["config", "check", "--set", "bus.control_rate_hz=1000"]) == 2
    captured = capsys.readouterr()
    assert "config OK" not in captured.out
    assert "exceeds the limit of 80%" in captured.err
    args = ["config", "check", "--set", "bus.control_rate_hz=1000"]
    assert main([*args, "--set", "bus.accept_overload=true"]) == 0
    assert "accepted on request" in capsys.readouterr().out


def test_config_check_refuses_a_path_that_leaves_the_joint_limit_margin(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["config", "check"]) == 0
    assert "reference path (circle_xz): every joint >= 3° inside its limits" in (
        capsys.readouterr().out
    )
    centred_on_neutral = "controller.trajectory.center_in_base_m=[0.275, 0.3885, -0.3636]"
    assert main(["config", "check", "--set", centred_on_neutral]) == 2
    captured = capsys.readouterr()
    assert "config OK" not in captured.out
    assert "elbow_flexion at t = " in captured.err
