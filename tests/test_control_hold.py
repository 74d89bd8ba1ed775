"""The joint-space hold law and the minimum-jerk move: the law's terms, saturation, and a
closed loop on the emulated arm (physics + sensors, no bus) with a hung weight."""

from __future__ import annotations

import numpy as np
import pytest

from berthil.calibration import PoseSelectionSettings, select_calibration_poses
from berthil.config import load_config
from berthil.control.hold import HoldGains, JointHold, MinimumJerkMove
from berthil.drives import DriveSet
from berthil.emulator.simulation import ArmSimulation
from berthil.errors import BerthilError
from berthil.model import ArmModel

GAINS = HoldGains((60.0, 60.0, 30.0, 30.0), (3.0, 3.0, 1.5, 1.5))


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel.from_mjcf()


@pytest.fixture(scope="module")
def hold(arm: ArmModel) -> JointHold:
    return JointHold(arm, DriveSet.load(), GAINS)


def test_at_the_target_the_law_is_gravity_plus_the_payload(arm: ArmModel, hold: JointHold) -> None:
    drives = DriveSet.load()
    q = np.deg2rad([10.0, 20.0, -30.0, -40.0])
    cmd = hold.command(q, np.zeros(4), q)
    assert np.allclose(cmd.torque_n_m, arm.gravity(q))
    assert np.allclose(cmd.current_ma, drives.torque_n_m_to_current_ma(arm.gravity(q)))
    loaded = hold.command(q, np.zeros(4), q, payload_mass_kg=1.5)
    weight = arm.jacobian_position(q).T @ np.array([0.0, 0.0, 1.5 * 9.81])
    assert np.allclose(loaded.torque_n_m - cmd.torque_n_m, weight)


def test_pd_terms_push_towards_the_target_and_damp(hold: JointHold) -> None:
    q = np.deg2rad([10.0, 20.0, -30.0, -40.0])
    base = hold.command(q, np.zeros(4), q).torque_n_m
    dq = np.deg2rad([1.0, -2.0, 0.5, -1.0])
    pd = hold.command(q, np.zeros(4), q + dq).torque_n_m - base
    assert np.allclose(pd, np.array(GAINS.stiffness_n_m_per_rad) * dq)
    v = np.array([0.2, -0.1, 0.3, -0.4])
    damp = hold.command(q, v, q).torque_n_m - base
    assert np.allclose(damp, -np.array(GAINS.damping_n_m_s_per_rad) * v)
    track = hold.command(q, v, q, v_target_rad_per_s=v).torque_n_m
    assert np.allclose(track, base)


def test_currents_saturate_at_each_drive_limit(hold: JointHold) -> None:
    q = np.zeros(4)
    cmd = hold.command(q, np.zeros(4), q + np.array([1.0, -1.0, 0.0, 0.0]))
    assert list(cmd.saturated) == [True, True, False, False]
    assert cmd.current_ma[0] == 3000.0 and cmd.current_ma[1] == -3000.0
    assert abs(cmd.torque_n_m[0]) > 14.4  # the law's torque is reported unsaturated


def test_bad_gains_are_refused(arm: ArmModel) -> None:
    with pytest.raises(BerthilError, match="non-negative"):
        JointHold(arm, DriveSet.load(), HoldGains((1.0, 1.0, 1.0), (0.0,) * 4))
    with pytest.raises(BerthilError, match="non-negative"):
        JointHold(arm, DriveSet.load(), HoldGains((1.0, -1.0, 1.0, 1.0), (0.0,) * 4))


def test_minimum_jerk_move_profile() -> None:
    q0 = np.array([0.0, 0.1, 0.2, 0.3])
    q1 = np.array([0.5, -0.3, 0.2, 0.0])
    move = MinimumJerkMove(q0, q1, max_speed_rad_per_s=0.5, start_time_s=2.0)
    assert move.duration_s == pytest.approx(1.875 * 0.5 / 0.5)
    assert np.array_equal(move.sample(1.0)[0], q0) and np.array_equal(move.sample(9.0)[0], q1)
    t = np.linspace(move.start_time_s, move.end_time_s, 201)
    q, v = zip(*(move.sample(x) for x in t), strict=True)
    q, v = np.array(q), np.array(v)
    assert np.max(np.abs(v)) == pytest.approx(0.5, rel=1e-3)
    fd = np.gradient(q, t, axis=0)
    assert np.allclose(fd, v, atol=2e-3)
    assert np.allclose(v[0], 0.0) and np.allclose(v[-1], 0.0)
    with pytest.raises(BerthilError, match="max speed"):
        MinimumJerkMove(q0, q1, 0.0)


def test_holds_a_calibration_pose_on_the_emulated_arm_with_a_hung_weight(arm: ArmModel) -> None:
    cfg = load_config()
    drives = DriveSet.load()
    emu = ArmSimulation.from_config(cfg)
    hold = JointHold(arm, drives, HoldGains.from_config(cfg.calibration.hold))
    target = select_calibration_poses(
        arm, PoseSelectionSettings.from_config(cfg.calibration, drives)
    ).poses_rad[0]
    r = emu.last_readings
    q = drives.counts_to_rad(r.position_counts.astype(float))
    move = MinimumJerkMove(q, target, 1.0, start_time_s=emu.time_s)
    saturated = False
    payload = 0.0
    while emu.time_s < move.end_time_s + 1.5:
        if payload == 0.0 and emu.time_s > move.end_time_s + 0.5:
            payload = max(cfg.calibration.weights_kg)
            emu.world.hang_payload(payload)
        qt, vt = move.sample(emu.time_s)
        q = drives.counts_to_rad(r.position_counts.astype(float))
        v = r.velocity_mrad_s / 1000.0
        cmd = hold.command(q, v, qt, v_target_rad_per_s=vt, payload_mass_kg=payload)
        saturated |= bool(np.any(cmd.saturated))
        r = emu.step_period(cmd.current_ma)
    truth = emu.truth()
    assert truth.payload_mass_kg == payload > 0.0
    assert not saturated
    # friction (0.15-0.3 N·m) over the stiffness leaves a fraction of a degree
    assert np.max(np.abs(np.rad2deg(truth.q_rad - target))) < 0.6
    assert np.max(np.abs(truth.v_rad_per_s)) < 1e-3
