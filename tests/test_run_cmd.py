"""``berthil run``: the controller against the in-process emulator from the command line."""

from __future__ import annotations

from pathlib import Path

import pytest
from calibration_helpers import LEAN_PROCEDURE
from loop_helpers import write_truth_results

from berthil.calibration import load_calibration
from berthil.calibration.errors import CalibrationFileError
from berthil.calibration.results import emulated_plant_id
from berthil.cli.main import main
from berthil.config import load_config
from berthil.model import ArmModel


def test_run_finishes_the_default_experiment_and_prints_its_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "results"
    write_truth_results(load_config(), results)
    args = [
        "run",
        "--duration-s", "6",
        "--set", f"calibration.results_dir={results}",
        "--set", f"log.folder={tmp_path / 'sessions'}",
        "--set", "telemetry.zenoh.enabled=false",
    ]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "stopped: finished (controlled stop)" in out
    assert "berthil calibrate" not in out  # results for this emulated arm: used as they are
    assert "state idle" in out
    rms_mm = float(out.split("RMS ")[1].split(" mm")[0])
    assert rms_mm < 2.0
    logs = list((tmp_path / "sessions").glob("*.mcap"))
    assert len(logs) == 1 and logs[0].stat().st_size > 10_000
    assert f"session log: {logs[0]}" in out


def test_run_against_the_emulator_calibrates_and_identifies_first_when_no_results_exist(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "results"
    args = [
        "run", "--no-status", "--duration-s", "0.5",
        "--set", f"calibration.results_dir={results}",
        "--set", f"log.folder={tmp_path / 'sessions'}",
        "--set", "telemetry.zenoh.enabled=false",
    ]  # fmt: skip
    for lean in LEAN_PROCEDURE:
        args += ["--set", lean]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "running `berthil calibrate` and `berthil identify` first" in out
    assert (results / "bridge_calibration.yaml").is_file()
    assert (results / "gravity_parameters.yaml").is_file()
    assert "stopped: finished (controlled stop)" in out
    # another seed is another emulated arm (other bridges): never its calibration
    model = ArmModel.from_mjcf()
    names = {"robot": model.robot_name, "joint_names": model.joint_names}
    cfg = load_config(overrides=[f"calibration.results_dir={results}"])
    load_calibration(cfg.calibration, **names, emulated_plant=emulated_plant_id(cfg.emulator))
    other = load_config(overrides=["emulator.seed=8"]).emulator
    with pytest.raises(CalibrationFileError, match="another emulated arm"):
        load_calibration(cfg.calibration, **names, emulated_plant=emulated_plant_id(other))


def test_run_on_external_drives_without_results_says_which_command_to_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [
        "run", "--mode", "realtime", "--emulator", "external",
        "--set", f"calibration.results_dir={tmp_path / 'none'}",
    ]  # fmt: skip
    assert main(args) == 2
    assert "run `berthil calibrate`" in capsys.readouterr().err


def test_run_refuses_a_path_outside_the_margin_before_enabling(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "results"
    write_truth_results(load_config(), results)
    centred_on_neutral = "controller.trajectory.center_in_base_m=[0.275, 0.3885, -0.3636]"
    args = ["run", "--set", f"calibration.results_dir={results}", "--set", centred_on_neutral]
    args += [
        "--set",
        f"log.folder={tmp_path / 'sessions'}",
        "--set",
        "telemetry.zenoh.enabled=false",
    ]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "elbow_flexion at t = " in err


def test_run_warns_of_a_scripted_push_that_would_drive_a_joint_into_its_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "results"
    write_truth_results(load_config(), results)
    push = "emulator.world.forces=[{profile: step, start_s: 2.5, duration_s: null,"
    push += " peak_force_n: [0.0, -8.0, 0.0]}]"
    hold = "controller.trajectory.kind=hold"
    args = ["run", "--set", f"calibration.results_dir={results}", "--set", hold, "--set", push]
    args += ["--set", f"log.folder={tmp_path / 'sessions'}", "--no-status", "--duration-s", "4"]
    args += ["--set", "telemetry.zenoh.enabled=false"]
    code = main(args)
    out, err = capsys.readouterr()
    assert "warning: the scripted pushes (predicted)" in err and "X_d" in err
    assert (
        "stopped: joint_limit" in out and code == 1
    )  # the run went ahead and its check stopped it
