"""Every shipped config file loads, and the experiments script what they say."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from berthil.config import load_config
from berthil.paths import CONFIG_DIR

LAYERS = sorted(
    str(p.relative_to(CONFIG_DIR.parent))
    for folder in ("experiments", "hardware")
    for p in (CONFIG_DIR / folder).glob("*.yaml")
)


def test_there_are_experiments_and_hardware_profiles() -> None:
    assert any(p.startswith("config/experiments/") for p in LAYERS)
    assert any(p.startswith("config/hardware/") for p in LAYERS)


@pytest.mark.parametrize("layer", LAYERS)
def test_every_shipped_layer_loads_on_the_defaults(layer: str) -> None:
    cfg = load_config([Path(CONFIG_DIR.parent, layer)])
    assert cfg.bus.node_ids == (1, 2, 3, 4)


def test_calibration_experiment_hangs_the_weights_when_it_says() -> None:
    from berthil.emulator import ArmSimulation

    cfg = load_config([CONFIG_DIR / "experiments" / "calibration_weights.yaml"])
    emu = ArmSimulation.from_config(cfg)
    hung = {}
    for t_s in (0.5, 2.0, 3.5, 5.0, 8.0, 9.5):
        while emu.time_s < t_s - 1e-9:
            emu.step_period(np.zeros(4))
        hung[t_s] = emu.truth().payload_mass_kg
    assert hung == {0.5: 0.0, 2.0: 0.5, 3.5: 0.0, 5.0: 1.0, 8.0: 2.0, 9.5: 0.0}
