"""``berthil report`` on a synthetic Fig. 5-like log: a second-order response to a step
force with known K_s, C_s, M_s (the paper's y axis: 20 N/m, 40 N·s/m, 2 kg)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from berthil.cli.main import main
from berthil.clock import ManualClock
from berthil.emulator.truth import GroundTruth
from berthil.telemetry.facade import Telemetry
from berthil.telemetry.samples import control_sample
from tests.telemetry_helpers import JOINTS, telemetry_config

K_S, C_S, M_S = 20.0, 40.0, 2.0
PERIOD_S = 0.002


def second_order_response(t_s: np.ndarray, force_n: np.ndarray) -> np.ndarray:
    """x(t) of M ẍ + C ẋ + K x = F, integrated with 20 substeps per sample (semi-implicit)."""
    x = v = 0.0
    out = np.zeros_like(t_s)
    h = PERIOD_S / 20
    for i, f in enumerate(force_n):
        out[i] = x
        for _ in range(20):
            v += h * (f - C_S * v - K_S * x) / M_S
            x += h * v
    return out


def write_fig5_log(tmp_path: Path) -> Path:
    cfg = telemetry_config(
        tmp_path,
        f"controller.reference.stiffness_n_per_m=[10.0, {K_S}, 10.0]",
        f"controller.reference.damping_n_s_per_m=[20.0, {C_S}, 20.0]",
        "telemetry.truth_every_n_cycles=5",
        zenoh=False,
    )
    n = 5000  # 10 s at 500 Hz
    t = np.arange(n) * PERIOD_S
    force = np.where((t >= 2.0) & (t < 5.0), 3.0, 0.0)  # a 3 N step push in y for 3 s
    y = second_order_response(t, force)
    rng = np.random.default_rng(5)
    x_d = np.array([0.25, 0.10, -0.15])
    clock = ManualClock()
    tel = Telemetry.from_config(cfg, clock=clock, joint_names=JOINTS, log_path=tmp_path / "f5.mcap")
    zeros4 = np.zeros(4)
    try:
        for k in range(n):
            x = x_d + np.array([0.0, y[k], 0.0]) + rng.normal(0.0, 2e-5, 3)
            f_meas = np.array([0.0, force[k], 0.0]) + rng.normal(0.0, 0.05, 3)
            tel.publish_control(
                control_sample(
                    cycle=k,
                    t_s=t[k],
                    state="compliant",
                    q_rad=zeros4,
                    v_rad_s=zeros4,
                    x_m=x,
                    x_r_m=x_d + np.array([0.0, y[k], 0.0]),
                    x_d_m=x_d,
                    f_ext_n=f_meas,
                    tau_measured_n_m=zeros4,
                    tau_gravity_n_m=zeros4,
                    current_ma=np.array(
                        [100.0, 2900.0 * force[k] / 3, 50.0, 3000.0 * (k % 700 == 0)]
                    ),
                    applied_current_ma=zeros4,
                    current_limit_ma=np.full(4, 3000.0),
                    saturated=np.zeros(4, bool),
                    c=1.0 - 0.5 * force[k] / 3,
                    dz=0.0,
                    f_hat_norm=0.0,
                    a_hat_norm=0.0,
                    b_hat_norm=0.0,
                    k_hat_norm=0.0,
                    lateness_s=0.0,
                )
            )
            tel.publish_truth(
                k, t[k], ground_truth(t[k], x_d + np.array([0.0, y[k], 0.0]), force[k])
            )
    finally:
        tel.close()
    assert tel.path is not None
    return tel.path


def ground_truth(t: float, hand: np.ndarray, f_y: float) -> GroundTruth:
    """What the emulator would report (only the hand and the force matter here)."""
    z4 = np.zeros(4)
    return GroundTruth(
        time_s=t,
        q_rad=z4,
        v_rad_per_s=z4,
        qacc_rad_per_s2=z4,
        position_ee_in_base=np.asarray(hand, dtype=float),
        velocity_ee_in_base=np.zeros(3),
        force_on_hand_in_base_n=np.array([0.0, -f_y, 0.0]),  # F_ext = -(force on the hand)
        payload_mass_kg=0.0,
        motor_torque_n_m=z4,
        sensor_torque_n_m=z4,
        applied_current_ma=z4,
        current_limit_active=np.zeros(4, bool),
        bridge_scale_counts_per_n_m=z4,
        bridge_offset_counts=z4,
        bridge_faults=("none",) * 4,
        active_events=(),
    )


def test_report_recovers_the_stiffness_of_a_second_order_push(tmp_path: Path) -> None:
    log = write_fig5_log(tmp_path)
    out = tmp_path / "report"
    assert main(["report", str(log), "-o", str(out)]) == 0
    for name in ("tracking.png", "forces.png", "saturation.png"):
        assert (out / name).stat().st_size > 10_000
    m = json.loads((out / "metrics.json").read_text())
    (push,) = m["pushes"]
    assert push["axis"] == "y" and push["start_s"] == pytest.approx(2.0, abs=0.01)
    assert push["stiffness_n_per_m"] == pytest.approx(K_S, rel=0.10)
    assert push["damping_n_s_per_m"] == pytest.approx(C_S, rel=0.15)
    assert push["configured"]["stiffness_n_per_m"] == K_S
    assert abs(push["stiffness_relative_error"]) < 0.10
    assert m["pushes_truth_force"][0]["stiffness_n_per_m"] == pytest.approx(K_S, rel=0.10)
    assert m["tracking_rms_m"]["y"] == pytest.approx(2e-5, rel=0.3)
    assert m["truth"]["hand_position_rms_m"]["y"] < 1e-4
    assert m["saturation"]["cycles"] == 8  # the 3000 mA spikes every 700 cycles
    assert m["c"]["min"] == pytest.approx(0.5) and m["late_cycles"]["count"] == 0
