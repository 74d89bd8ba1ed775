"""Typed, strict configuration: YAML layers in ``config/`` loaded into frozen dataclasses."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from berthil.config.loader import load_file, load_layers, read_yaml
from berthil.config.schema import BerthilConfig
from berthil.config.typed import bounds, convert, to_plain
from berthil.paths import DEFAULT_CONFIG_PATH

__all__ = [
    "BerthilConfig",
    "bounds",
    "convert",
    "load_config",
    "load_file",
    "load_layers",
    "read_yaml",
    "to_plain",
]


def load_config(
    files: Sequence[str | Path] = (),
    overrides: Sequence[str] = (),
    *,
    defaults: bool = True,
) -> BerthilConfig:
    """Load berthil's config: ``config/default.yaml``, then ``files`` in order, then ``overrides``.

    Args:
        files: further YAML files (experiments, hardware profiles), later ones win.
        overrides: ``key.path=value`` assignments (``--set`` on the command line).
        defaults: start from ``config/default.yaml`` (False: ``files`` must be complete).

    Raises:
        berthil.errors.ConfigError: naming the file, the key path and what is allowed.
    """
    layers = [DEFAULT_CONFIG_PATH] if defaults else []
    layers += [Path(f) for f in files]
    return load_layers(BerthilConfig, layers, overrides)
