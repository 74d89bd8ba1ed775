"""The typed, strict config: every error names the file, the key path and what is allowed."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from berthil.config import BerthilConfig, load_config
from berthil.drives import DriveSet
from berthil.errors import ConfigError
from berthil.paths import DEFAULT_CONFIG_PATH


def write(tmp_path: Path, name: str, doc: object) -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    return p


def test_default_config_loads_into_frozen_typed_objects() -> None:
    cfg = load_config()
    assert isinstance(cfg, BerthilConfig)
    assert cfg.bus.node_ids == (1, 2, 3, 4)
    assert cfg.controller.reference.stiffness_n_per_m == (10.0, 20.0, 10.0)
    assert isinstance(cfg.bus.control_rate_hz, float)
    with pytest.raises(AttributeError):
        cfg.bus.control_rate_hz = 1.0  # type: ignore[misc]


def test_typo_in_key_is_refused_with_path_file_and_suggestion(tmp_path: Path) -> None:
    p = write(tmp_path, "exp.yaml", {"controller": {"reference": {"stifness_n_per_m": [1, 2, 3]}}})
    with pytest.raises(ConfigError) as ei:
        load_config([p])
    err = ei.value
    assert err.key_path == "controller.reference.stifness_n_per_m"
    assert err.source == str(p)
    assert "unknown key" in str(err)
    assert "stiffness_n_per_m" in str(err)  # the suggestion and the allowed keys


def test_out_of_range_element_names_the_index(tmp_path: Path) -> None:
    p = write(
        tmp_path, "exp.yaml", {"controller": {"reference": {"stiffness_n_per_m": [1, -5, 3]}}}
    )
    with pytest.raises(ConfigError) as ei:
        load_config([p])
    assert ei.value.key_path == "controller.reference.stiffness_n_per_m[1]"
    assert ei.value.source == str(p)
    assert ">= 0.0" in ei.value.reason and "-5" in ei.value.reason


def test_wrong_type_is_refused(tmp_path: Path) -> None:
    p = write(tmp_path, "exp.yaml", {"bus": {"control_rate_hz": "fast"}})
    with pytest.raises(ConfigError) as ei:
        load_config([p])
    assert ei.value.key_path == "bus.control_rate_hz"
    assert "expected a number" in ei.value.reason and "'fast'" in ei.value.reason


@pytest.mark.parametrize(
    ("override", "key_path", "fragment"),
    [
        ("bus.accept_overload=1", "bus.accept_overload", "expected true or false"),
        ("bus.node_ids=[1, 2.5]", "bus.node_ids[1]", "expected an integer"),
        ("bus.node_ids=[1, 200]", "bus.node_ids[1]", "<= 127"),
        ("bus.node_ids=[1, 1]", "bus.node_ids", "unique"),
        ("controller.reference.mass_kg=[1, 2]", "controller.reference.mass_kg", "exactly 3"),
        ("controller.anti_windup.k_f_n=.nan", "controller.anti_windup.k_f_n", "finite"),
        ("bus.tpdo2_every_n_syncs=0", "bus.tpdo2_every_n_syncs", ">= 1"),
        ("bus.heartbeat_consumer_time_ms=50", "bus.heartbeat_consumer_time_ms", "must exceed"),
        ("bus.bitrate=500000", "bus.bitrate", "did you mean 'bitrate_bit_per_s'"),
    ],
)
def test_bad_overrides_name_the_key_path(override: str, key_path: str, fragment: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=[override])
    assert ei.value.key_path == key_path
    assert ei.value.source == "--set"
    assert fragment in str(ei.value)


def test_override_sets_a_list_element_and_a_scalar() -> None:
    cfg = load_config(
        overrides=["controller.reference.stiffness_n_per_m[1]=30", "bus.channel=vcan0"]
    )
    assert cfg.controller.reference.stiffness_n_per_m == (10.0, 30.0, 10.0)
    assert cfg.bus.channel == "vcan0"


def test_override_syntax_errors() -> None:
    with pytest.raises(ConfigError, match=r"expected KEY\.PATH=VALUE"):
        load_config(overrides=["bus.channel"])
    with pytest.raises(ConfigError, match="no such list element") as ei:
        load_config(overrides=["controller.reference.mass_kg[7]=1"])
    assert ei.value.key_path == "controller.reference.mass_kg[7]"


def test_missing_required_value_without_defaults(tmp_path: Path) -> None:
    doc = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    del doc["controller"]["anti_windup"]["delta"]
    p = write(tmp_path, "full.yaml", doc)
    with pytest.raises(ConfigError) as ei:
        load_config([p], defaults=False)
    assert ei.value.key_path == "controller.anti_windup.delta"
    assert "missing required value" in ei.value.reason
    assert ei.value.source == str(p)


def test_error_names_the_layer_that_set_the_value(tmp_path: Path) -> None:
    good = write(tmp_path, "hw.yaml", {"bus": {"channel": "vcan0"}})
    bad = write(tmp_path, "exp.yaml", {"bus": {"bitrate_bit_per_s": 5}})
    with pytest.raises(ConfigError) as ei:
        load_config([good, bad])
    assert ei.value.source == str(bad)
    assert ei.value.key_path == "bus.bitrate_bit_per_s"


def test_later_layers_win_and_hardware_profiles_load() -> None:
    cfg = load_config(["config/hardware/socketcan_vcan0.yaml"])
    assert (cfg.bus.interface, cfg.bus.channel) == ("socketcan", "vcan0")
    rc = load_config(["config/hardware/python_can_rc.yaml"])
    assert rc.bus.interface is None and rc.bus.channel is None


def test_yaml_syntax_error_duplicate_key_and_missing_file(tmp_path: Path) -> None:
    bad = write(tmp_path, "bad.yaml", "bus: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML") as ei:
        load_config([bad])
    assert ei.value.source == str(bad)
    dup = write(tmp_path, "dup.yaml", "bus:\n  channel: a\n  channel: b\n")
    with pytest.raises(ConfigError, match="duplicate key 'channel'"):
        load_config([dup])
    with pytest.raises(ConfigError, match="cannot read file"):
        load_config([tmp_path / "nope.yaml"])
    top = write(tmp_path, "list.yaml", "- 1\n- 2\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_config([top])


def test_drive_params_load_and_refuse_bad_values(tmp_path: Path) -> None:
    drives = DriveSet.load()
    assert drives.node_ids == (1, 2, 3, 4)
    # ±3000 mA at 4.8 N·m/A on the shoulder joints (drivers/drive_params.yaml assumption)
    assert drives.joints[0].max_torque_n_m == pytest.approx(14.4)
    doc = yaml.safe_load(Path("drivers/drive_params.yaml").read_text())
    doc["joints"]["elbow_flexion"]["bridge"]["adc_bits"] = 24
    p = write(tmp_path, "params.yaml", doc)
    with pytest.raises(ConfigError) as ei:
        DriveSet.load(p)
    assert ei.value.key_path == "joints.elbow_flexion.bridge.adc_bits"
    assert "<= 16" in ei.value.reason


def test_drive_params_must_match_model_joints() -> None:
    drives = DriveSet.load()
    with pytest.raises(ConfigError, match="do not match the model's joints"):
        drives.check_joint_names(["a", "b", "c", "d"], "drive_params.yaml")


def test_drive_conversions_round_trip() -> None:
    import numpy as np

    drives = DriveSet.load()
    current = np.array([3000.0, -1500.0, 10.0, 0.0])
    torque = drives.current_ma_to_torque_n_m(current)
    np.testing.assert_allclose(torque, [14.4, -7.2, 0.03, 0.0])
    np.testing.assert_allclose(drives.torque_n_m_to_current_ma(torque), current)
    q = np.array([0.1, -0.5, 1.2, -0.7])
    np.testing.assert_allclose(drives.counts_to_rad(drives.rad_to_counts(q)), q, atol=2.5e-5)
    # 2 mV/V × 5 V over 40 N·m, × 200, on a ±2.5 V 16-bit ADC: 655.36 counts/(N·m)
    assert drives.joints[0].bridge.nominal_counts_per_n_m == pytest.approx(655.36)


# --------------------------------------------------------------------------- unsafe together


@pytest.mark.parametrize("word", ["yes", "no", "on", "off", "Yes", "y"])
def test_booleans_are_true_or_false_only(tmp_path: Path, word: str) -> None:
    # YAML 1.1 reads yes/no/on/off as booleans: a typo or a habit would flip a safety switch.
    with pytest.raises(ConfigError, match="expected true or false") as ei:
        load_config(overrides=[f"bus.accept_overload={word}"])
    assert (ei.value.source, ei.value.key_path) == ("--set", "bus.accept_overload")
    f = write(tmp_path, "overload.yaml", f"bus:\n  accept_overload: {word}\n")
    with pytest.raises(ConfigError, match="expected true or false") as ei:
        load_config([f])
    assert ei.value.source == str(f)
    assert load_config(overrides=["bus.accept_overload=true"]).bus.accept_overload is True
    assert load_config(overrides=["bus.accept_overload=FALSE"]).bus.accept_overload is False


def test_a_string_value_that_reads_like_a_yaml_1_1_boolean_stays_a_string() -> None:
    cfg = load_config(overrides=["bus.channel=on"])
    assert cfg.bus.channel == "on"


def test_yaml_syntax_error_is_one_line_with_file_line_and_column(tmp_path: Path) -> None:
    bad = write(tmp_path, "bad.yaml", "bus:\n  channel: a\n   interface: b\n")
    with pytest.raises(ConfigError) as ei:
        load_config([bad])
    err = ei.value
    assert (err.source, err.line, err.column) == (str(bad), 3, 13)
    text = str(err)
    assert "\n" not in text
    assert text.startswith(f"{bad}:3:13: invalid YAML: mapping values are not allowed here")


@pytest.mark.parametrize(
    ("rate_hz", "watchdog_ms", "ok"),
    [
        (500.0, 20, True),
        (500.0, 4, True),  # 2 periods
        (500.0, 50, True),  # 25 periods
        (500.0, 3, False),  # a single late cycle would trip every drive
        (500.0, 51, False),
        (500.0, 1000, False),  # a silent master would leave current on the arm for 1 s
        (100.0, 200, True),
        (100.0, 10, False),
    ],
)
def test_command_watchdog_must_fit_the_control_period(
    rate_hz: float, watchdog_ms: int, ok: bool
) -> None:
    overrides = [
        f"bus.control_rate_hz={rate_hz:g}",
        f"driver.command_watchdog_time_ms={watchdog_ms}",
    ]
    if ok:
        assert load_config(overrides=overrides).driver.command_watchdog_time_ms == watchdog_ms
        return
    with pytest.raises(ConfigError, match="control periods") as ei:
        load_config(overrides=overrides)
    assert ei.value.key_path == "driver.command_watchdog_time_ms"
    assert ei.value.source == "--set"
    assert f"{rate_hz:g} Hz" in str(ei.value)


@pytest.mark.parametrize(
    ("overrides", "key_path", "fragment"),
    [
        (  # consumer only 40 ms above a 100 ms producer: one late heartbeat trips it
            ["bus.heartbeat_consumer_time_ms=140"],
            "bus.heartbeat_consumer_time_ms",
            ">= 150 ms",
        ),
        (  # at 100 Hz three periods are 30 ms: more than half of a 20 ms producer time
            [
                "bus.control_rate_hz=100",
                "driver.command_watchdog_time_ms=100",
                "bus.heartbeat_producer_time_ms=20",
                "bus.heartbeat_consumer_time_ms=45",
            ],
            "bus.heartbeat_consumer_time_ms",
            ">= 50 ms",
        ),
        (["driver.max_missed_cycles=25"], "driver.max_missed_cycles", "at most 24"),
        (["driver.enable_timeout_s=0.01"], "driver.enable_timeout_s", "10 control periods"),
        (
            ["emulator.drive.current_loop_time_constant_s=0.002"],
            "driver.applied_current_window_cycles",
            "at least 6",
        ),
    ],
)
def test_values_each_valid_but_unsafe_together_are_refused(
    overrides: list[str], key_path: str, fragment: str
) -> None:
    with pytest.raises(ConfigError) as ei:
        load_config(overrides=overrides)
    assert ei.value.key_path == key_path
    assert fragment in str(ei.value)


def test_the_limits_of_the_cross_checks_are_accepted() -> None:
    cfg = load_config(
        overrides=[
            "bus.heartbeat_consumer_time_ms=150",
            "driver.max_missed_cycles=24",
            "driver.command_watchdog_time_ms=50",
            "driver.enable_timeout_s=0.02",
            "emulator.drive.current_loop_time_constant_s=0.002",
            "driver.applied_current_window_cycles=6",
        ]
    )
    assert cfg.bus.heartbeat_consumer_time_ms == 150 and cfg.driver.max_missed_cycles == 24
