"""Config schema of the drive emulator (``emulator:`` in config/default.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field

from berthil.config.typed import bounds


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """The emulated BERT II arm: physics, sensors, outside world, faults."""

    seed: int = field(metadata=bounds(ge=0))
