"""The emulated holding brake: a disabled drive's joint is held, an enabled one is free."""

from __future__ import annotations

import math

import numpy as np

from berthil.config import load_config
from berthil.emulator import ArmSimulation


def _run(
    overrides: list[str], enabled: bool, duration_s: float = 1.5
) -> tuple[float, ArmSimulation]:
    em = ArmSimulation.from_config(load_config(overrides=overrides))
    q0 = em.plant.q_rad
    on = np.full(4, enabled)
    for _ in range(round(duration_s / em.control_period_s)):
        em.step_period(np.zeros(4), on)
    return float(np.max(np.abs(em.plant.q_rad - q0))), em


def test_brakes_hold_the_arm_while_the_drives_are_disabled() -> None:
    moved, em = _run([], enabled=False)
    assert moved < math.radians(0.2)
    assert em.truth().brake_engaged.all()
    # the gauges still carry the arm's weight (the brake is on the drive side)
    assert abs(em.truth().sensor_torque_n_m[1]) > 3.0


def test_without_brakes_a_disabled_arm_falls() -> None:
    moved, em = _run(["emulator.drive.brake.enabled=false"], enabled=False)
    assert moved > math.radians(5.0)
    assert not em.truth().brake_engaged.any()


def test_enabling_the_drives_releases_the_brakes() -> None:
    moved, em = _run([], enabled=True)  # enabled at 0 mA: nothing holds the arm
    assert moved > math.radians(5.0)
    assert not em.truth().brake_engaged.any()
