"""Shared pieces of the telemetry and session-log tests.

``run_emulated_arm`` runs the emulated arm in a lock-step session whose
``add_frame_tap`` feeds the session log every frame the master sends or receives.
"""

from __future__ import annotations

import socket
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from berthil.config import BerthilConfig, load_config
from berthil.session import LockstepSession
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


def run_emulated_arm(cfg: BerthilConfig, cycles: int, **telemetry_kwargs: Any) -> Telemetry:
    """Bring the emulated arm up in a lock-step session whose frame tap feeds the log, run
    ``cycles`` cycles publishing control (from the feedback), drives and truth; close."""
    session = LockstepSession.from_config(cfg)
    tel = Telemetry.from_config(
        cfg, clock=session.clock, joint_names=JOINTS, seed=7, **telemetry_kwargs
    )
    session.add_frame_tap(tel.frame_tap)  # before the drives boot
    try:
        tel.event("state", "bring_up", t_s=session.time_s)
        session.start()
        tel.event("state", "running", t_s=session.time_s)
        current = np.zeros(4)
        limit_ma = session.client.current_limit_ma
        for k in range(cycles):
            fb = session.step(current)
            current = np.array([400.0, -300.0, 200.0, -100.0]) * np.sin(0.02 * k)
            tel.publish_drives(fb, session.health)
            tel.publish_truth(fb.cycle, fb.t_s, session.truth)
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
                    current_limit_ma=limit_ma,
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
        tel.event("state", "stopping", t_s=session.time_s)
    finally:
        session.close()
        tel.close()
    return tel
