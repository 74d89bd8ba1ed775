"""Acceptance: a session recorded by python-can's logger decodes with the DBC in cantools."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
from fake_drive import make_rig

from berthil.paths import DRIVERS_DIR


def test_candump_log_of_a_session_decodes_to_named_signals_with_units(tmp_path: Path) -> None:
    log = tmp_path / "session.log"
    with make_rig(bring_up=False) as rig:
        listener_bus: Any = can.Bus(interface="virtual", channel=rig.channel)  # hears both ends
        writer = can.Logger(str(log))  # .log: can.io.CanutilsLogWriter, candump -L format
        assert isinstance(writer, can.io.CanutilsLogWriter)
        notifier = can.Notifier(listener_bus, [writer], timeout=0.05)
        try:
            rig.fake.set(1, position_counts=2048, bridge_counts=321)
            rig.fake.set(3, position_counts=-4096, velocity_mrad_s=-1500)
            rig.client.bring_up()
            for _ in range(60):  # 120 ms of (manual) time: heartbeats in OPERATIONAL too
                rig.cycle(np.array([500.0, -250.0, 1000.0, 0.0]))
            rig.fake.settle()
            deadline = time.monotonic() + 5.0
            while not listener_bus.queue.empty() and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            notifier.stop()  # joins after the last frame dequeued; stops (closes) the writer
            listener_bus.shutdown()
    text = log.read_text()
    assert text.startswith("(") and f" {rig.channel} 080#" in text  # candump -L lines

    with log.open() as stdin:
        res = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(DRIVERS_DIR / "bert2.dbc")],
            stdin=stdin,
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert res.returncode == 0, res.stderr
    out = res.stdout
    rad_per_count = 2 * math.pi / 131072
    for expected in (
        "BERT2_Command_N1(",
        "CurrentSetpoint: 500 mA",
        "CurrentSetpoint: -250 mA",
        "CurrentSetpoint: 1000 mA",
        "EnableOperation: Enable",
        "BERT2_FeedbackFast_N1(",
        f"Position: {2048 * rad_per_count} rad",
        f"Position: {-4096 * rad_per_count} rad",
        "Velocity: -1.5 rad/s",
        "BridgeRaw: 321 counts",
        "OperationEnabled: Active",
        "BERT2_FeedbackSlow_N2(",
        "AppliedCurrent: -250 mA",
        "Heartbeat_N4(",
        "NMT_State: Operational",
        "NMT_Command: Start",
    ):
        assert expected in out, f"{expected!r} not in cantools output"
