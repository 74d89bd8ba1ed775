"""The control law closed around the emulated arm's physics (no bus): it tracks the Fig. 4
circle, yields to a push as eq. (8) says, and the anti-windup compensator keeps a clamped
hand from winding the adaptation up.

These runs use the emulator's physics directly (``ArmEmulator.step_period``) with the
drives' unit conversions, and the true external force as the F_ext estimate where one is
needed (a stand-in for the calibration's estimate). Ground truth scores the runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pytest

from berthil.config import load_config
from berthil.control.law import ComplianceController
from berthil.control.posture import effort
from berthil.control.trajectory import trajectory_from_config
from berthil.emulator import ArmEmulator
from berthil.model import ArmModel
from berthil.paths import CONFIG_DIR

FloatArray = npt.NDArray[np.float64]


@dataclass
class Run:
    t_s: FloatArray
    x: FloatArray  # true hand position (n, 3)
    x_r: FloatArray
    x_d: FloatArray
    c: FloatArray
    current_ma: FloatArray  # (n, 4)
    f_hat_norm: FloatArray
    k_hat_norm: FloatArray
    effort_n_m: FloatArray
    saturated: FloatArray

    def rms_error_m(self, after_s: float, against: str = "x_r") -> float:
        ref = getattr(self, against)
        mask = self.t_s > after_s
        return float(np.sqrt(np.mean(np.sum((self.x[mask] - ref[mask]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


def run_closed_loop(
    overrides: list[str], duration_s: float, *, use_true_force: bool, layers: tuple[str, ...] = ()
) -> Run:
    cfg = load_config([CONFIG_DIR / "experiments" / f for f in layers], overrides)
    period = 1.0 / cfg.bus.control_rate_hz
    em = ArmEmulator.from_config(cfg)
    drives = em.drives
    model = ArmModel.from_mjcf()
    ctl = ComplianceController(model, drives, cfg.controller, period)
    readings = em.reset()
    q = drives.counts_to_rad(readings.position_counts.astype(np.float64))
    v = readings.velocity_mrad_s * 1e-3
    ctl.reset(q)
    traj = trajectory_from_config(cfg.controller.trajectory, model.position_ee_in_base(q).tolist())
    km = cfg.controller.posture.activation_n_m
    n = round(duration_s / period)
    rows = []
    zero = [0.0, 0.0, 0.0]
    for k in range(n):
        x_r, xd_r, xdd_r = traj.sample(k * period)
        f_ext = (-em.plant.force_on_hand_in_base_n).tolist() if use_true_force else zero
        current = ctl.step(q, v, x_r, xd_r, xdd_r, f_ext)
        readings = em.step_period(np.array(current))
        q = drives.counts_to_rad(readings.position_counts.astype(np.float64))
        v = readings.velocity_mrad_s * 1e-3
        rows.append(
            (
                (k + 1) * period,
                *em.plant.position_ee_in_base,
                *traj.sample((k + 1) * period)[0],
                *ctl.reference.deviation_m,
                ctl.c,
                *current,
                math.sqrt(sum(f * f for f in ctl.f_hat)),
                float(np.linalg.norm(ctl.k_hat)),
                effort(model.gravity(q), km),
                float(ctl.saturated),
            )
        )
    r = np.array(rows)
    x_r = r[:, 4:7]
    return Run(
        t_s=r[:, 0],
        x=r[:, 1:4],
        x_r=x_r,
        x_d=x_r + r[:, 7:10],
        c=r[:, 10],
        current_ma=r[:, 11:15],
        f_hat_norm=r[:, 15],
        k_hat_norm=r[:, 16],
        effort_n_m=r[:, 17],
        saturated=r[:, 18],
    )


def test_tracks_the_fig4_circle_and_the_posture_torque_lowers_the_effort() -> None:
    with_posture = run_closed_loop([], 10.0, use_true_force=False)
    assert with_posture.rms_error_m(after_s=5.0) < 1e-3
    assert np.all(np.abs(with_posture.current_ma) <= 3000.0)
    without = run_closed_loop(["controller.posture.enabled=false"], 10.0, use_true_force=False)
    late = with_posture.t_s > 5.0
    assert with_posture.effort_n_m[late].mean() < without.effort_n_m[late].mean() - 0.05


def test_a_push_moves_the_hand_by_force_over_stiffness() -> None:
    """Fig. 6 compliance (K_s = 50 N/m, C_s = 30 N·s/m, M_s = 2 kg) and a 2 N step along y."""
    stiffness, push = 50.0, 2.0
    overrides = [
        "controller.trajectory.kind=hold",
        "controller.trajectory.center_in_base_m=null",
        f"controller.reference.stiffness_n_per_m=[{stiffness}, {stiffness}, {stiffness}]",
        "controller.reference.damping_n_s_per_m=[30.0, 30.0, 30.0]",
        "emulator.world.forces=[{profile: step, start_s: 2.0, duration_s: null,"
        f" peak_force_n: [0.0, {push}, 0.0]}}]",
    ]
    run = run_closed_loop(overrides, 6.5, use_true_force=True)
    end = run.t_s > 6.0
    displacement_d = (run.x_d - run.x_r)[end].mean(axis=0)
    displacement = (run.x - run.x_r)[end].mean(axis=0)
    expected = push / stiffness  # 4 cm, along the push
    assert displacement_d[1] == pytest.approx(expected, rel=0.05)
    assert displacement[1] == pytest.approx(expected, rel=0.05)
    assert np.all(np.abs(displacement[[0, 2]]) < 0.1 * expected)


def test_anti_windup_keeps_a_clamped_hand_from_winding_up_the_adaptation() -> None:
    """Fig. 7: the hand clamped from 4 s to 9 s while the circle goes on, then released."""
    runs = {
        enabled: run_closed_loop(
            [f"controller.anti_windup.enabled={str(enabled).lower()}"],
            11.0,
            use_true_force=False,
            layers=("windup_clamp.yaml",),
        )
        for enabled in (True, False)
    }
    on, off = runs[True], runs[False]
    clamp = (on.t_s >= 4.0) & (on.t_s < 9.0)
    outside = ~clamp
    assert np.mean(on.c[outside] == 1.0) >= 0.95
    assert off.f_hat_norm[clamp].max() > 10.0 * on.f_hat_norm[clamp].max()
    assert off.k_hat_norm[clamp].max() > 10.0 * on.k_hat_norm[clamp].max()
    after = (on.t_s > 9.0) & (on.t_s <= 11.0)
    err_on = np.linalg.norm(on.x - on.x_r, axis=1)[after]
    err_off = np.linalg.norm(off.x - off.x_r, axis=1)[after]
    assert err_on[-200:].max() < 5e-3  # back on the circle within 2 s of the release
    assert err_off.max() > 3.0 * err_on.max()
