"""Where the project's data lives: the arm model, the drives' contract, the config.

berthil is installed from its source tree (``pip install -e .``); the top-level
folders ``models/``, ``drivers/`` and ``config/`` sit next to the package.
"""

from __future__ import annotations

from pathlib import Path

REPO_ROOT: Path = Path(__file__).resolve().parent.parent
MODELS_DIR: Path = REPO_ROOT / "models"
DRIVERS_DIR: Path = REPO_ROOT / "drivers"
CONFIG_DIR: Path = REPO_ROOT / "config"

ARM_MODEL_PATH: Path = MODELS_DIR / "bert2_arm.xml"
DEFAULT_CONFIG_PATH: Path = CONFIG_DIR / "default.yaml"


def resolve(path: str | Path) -> Path:
    """Resolve a path from config: absolute paths as given, relative ones from the repo root."""
    p = Path(path)
    return p if p.is_absolute() else REPO_ROOT / p
