"""Shared pieces of the telemetry and session-log tests.

``berthil_run`` runs ``berthil run`` (lock-step, in this process) with the stand-in
calibration results of ``truth_results`` and returns its session log; ``read_log`` reads
a log with the ``mcap`` library only.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from tcp_helpers import free_port

from berthil.cli.main import main
from berthil.config import BerthilConfig, load_config

Tap = Callable[[float, int, bytes, bool], None]
JOINTS = ["shoulder_flexion", "shoulder_abduction", "humeral_rotation", "elbow_flexion"]


def telemetry_config(
    tmp_path: Path,
    *overrides: str,
    port: int | None = None,
    zenoh: bool = True,
    channel: str | None = None,
) -> BerthilConfig:
    """Config for a test: its own free port, its own channel, logs under ``tmp_path``."""
    port = free_port() if port is None else port
    return load_config(
        overrides=[
            f"telemetry.zenoh.listen=[tcp/127.0.0.1:{port}]",
            f"telemetry.zenoh.enabled={'true' if zenoh else 'false'}",
            f"log.folder={tmp_path / 'sessions'}",
            f"bus.channel={channel or 'tel' + uuid.uuid4().hex[:12]}",
            *overrides,
        ]
    )


def endpoint(cfg: BerthilConfig) -> str:
    return cfg.telemetry.zenoh.listen[0]


def synthetic_control(cycle: int, t_s: float) -> dict[str, Any]:
    """A deterministic control sample's fields (a slow sine on every field), for
    ``Telemetry.publish_control(**fields)``."""
    s = np.sin(0.01 * cycle)
    v3 = np.array([0.3, 0.1, -0.2]) + 0.01 * s
    v4 = np.array([0.05, 0.78, 0.03, -0.76]) + 0.02 * s
    return dict(
        cycle=cycle,
        t_s=t_s,
        state="tracking",
        q_rad=v4,
        v_rad_s=0.1 * v4,
        x_m=v3,
        x_r_m=v3 + 0.001,
        x_d_m=v3 - 0.001,
        f_ext_n=np.array([0.0, 3.0 * s, 0.0]),
        tau_measured_n_m=v4,
        tau_gravity_n_m=v4 * 0.9,
        current_ma=1000.0 * v4,
        applied_current_ma=np.round(1000.0 * v4),
        current_limit_ma=np.full(4, 3000.0),
        saturated=np.zeros(4, dtype=bool),
        c=0.5 + 0.5 * s,
        dz=0.0,
        f_hat_norm=1.0,
        a_hat_norm=2.0,
        b_hat_norm=3.0,
        k_hat_norm=4.0,
        lateness_s=0.0,
    )


@pytest.fixture(scope="session")
def truth_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Calibration result files for a perfect calibration of the default emulator (what
    ``berthil calibrate`` + ``identify`` would find), written once per test session."""
    from loop_helpers import write_truth_results

    results = tmp_path_factory.mktemp("truth_results")
    write_truth_results(load_config(), results)
    return results


def berthil_run(tmp_path: Path, results: Path, *args: str) -> Path:
    """``berthil run ARGS`` in lock-step with ``results`` as the calibration, its log under
    ``tmp_path`` (Zenoh off, no live status); returns the one session log it wrote."""
    folder = tmp_path / "sessions"
    argv = [
        "run", *args, "--no-status",
        "--set", f"calibration.results_dir={results}",
        "--set", f"log.folder={folder}",
        "--set", "telemetry.zenoh.enabled=false",
    ]  # fmt: skip
    assert main(argv) == 0
    (log,) = folder.glob("*.mcap")
    return log


def read_log(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """``topic -> [(log_time, payload)]`` in file order, with the mcap library only."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.data))
    return out
