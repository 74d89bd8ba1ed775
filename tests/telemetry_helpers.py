"""Shared pieces of the telemetry and session-log tests.

``TappedBus`` and ``run_emulated_arm`` stand in for the lock-step session's
``add_frame_tap`` wiring until it lands (TEAM.md): a python-can bus that reports every
frame the master sends or receives as ``tap(timestamp_s, arbitration_id, data, is_rx)``.
"""

from __future__ import annotations

import socket
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from berthil.clock import Clock, ManualClock
from berthil.config import BerthilConfig, load_config
from berthil.driver import DriveClient
from berthil.driver.bus import open_bus
from berthil.emulator.runner import EmulatedArm
from berthil.telemetry.facade import Telemetry
from berthil.telemetry.samples import control_sample
from berthil.telemetry.schemas import ControlSample

Tap = Callable[[float, int, bytes, bool], None]
JOINTS = ["shoulder_flexion", "shoulder_abduction", "humeral_rotation", "elbow_flexion"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


def synthetic_control(cycle: int, t_s: float) -> ControlSample:
    """A deterministic control sample (a slow sine on every field)."""
    s = np.sin(0.01 * cycle)
    v3 = np.array([0.3, 0.1, -0.2]) + 0.01 * s
    v4 = np.array([0.05, 0.78, 0.03, -0.76]) + 0.02 * s
    return control_sample(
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


class TappedBus(can.BusABC):
    """The master's bus with a frame tap on ``send`` and ``recv`` (clock time stamps)."""

    def __init__(self, cfg: BerthilConfig, tap: Tap, clock: Clock) -> None:
        self._inner = open_bus(cfg.bus)
        self._tap = tap
        self._clock = clock
        self.channel_info = f"tapped {self._inner.channel_info}"
        super().__init__(channel=cfg.bus.channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)
        self._tap(self._clock.now_s(), msg.arbitration_id, bytes(msg.data), False)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout), False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = super().recv(timeout)
        if msg is not None:
            self._tap(self._clock.now_s(), msg.arbitration_id, bytes(msg.data), True)
        return msg

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


def run_emulated_arm(cfg: BerthilConfig, cycles: int, **telemetry_kwargs: Any) -> Telemetry:
    """Bring the emulated arm up through a tapped drive client, run ``cycles`` lock-step
    cycles publishing control (from the feedback), drives and truth; close; return it."""
    clock = ManualClock(0.0)
    tel = Telemetry.from_config(cfg, clock=clock, joint_names=JOINTS, seed=7, **telemetry_kwargs)
    bus = TappedBus(cfg, tel.frame_tap, clock)  # on the bus before the drives boot
    arm = EmulatedArm(cfg).start()
    client = DriveClient.from_config(cfg, clock=clock, bus=bus)
    try:
        tel.event("state", "bring_up", t_s=clock.now_s())
        client.bring_up()
        arm.stop()
        tel.event("state", "running", t_s=clock.now_s())
        for k in range(cycles):
            clock.advance(client.cycle_period_s)
            client.sync()
            arm.pump()
            fb = client.collect()
            current = np.array([400.0, -300.0, 200.0, -100.0]) * np.sin(0.02 * k)
            client.send_commands(current)
            tel.publish_drives(fb, client.health)
            tel.publish_truth(fb.cycle, fb.t_s, arm.truth_now)
            tel.publish_control(
                control_sample(
                    cycle=fb.cycle,
                    t_s=fb.t_s,
                    state="emulated",
                    q_rad=fb.q_rad,
                    v_rad_s=fb.v_rad_s,
                    x_m=np.zeros(3),
                    x_r_m=np.zeros(3),
                    x_d_m=np.zeros(3),
                    f_ext_n=np.zeros(3),
                    tau_measured_n_m=np.zeros(4),
                    tau_gravity_n_m=np.zeros(4),
                    current_ma=current,
                    applied_current_ma=fb.applied_current_ma,
                    current_limit_ma=client.current_limit_ma,
                    saturated=fb.current_limit_active,
                    c=1.0,
                    dz=0.0,
                    f_hat_norm=0.0,
                    a_hat_norm=0.0,
                    b_hat_norm=0.0,
                    k_hat_norm=0.0,
                    lateness_s=0.0,
                )
            )
        tel.event("state", "stopping", t_s=clock.now_s())
        arm.start()
        client.shutdown()
        arm.stop()
        while bus.recv(0.05) is not None:  # frames that arrived after the notifier stopped
            pass
    finally:
        client.shutdown()
        arm.close()
        bus.shutdown()
        tel.close()
    return tel
