"""The pure core imports no I/O library (STYLE.md, convention 1)."""

from __future__ import annotations

import subprocess
import sys

import pytest

EDGE_MODULES = ("can", "zenoh", "mcap", "mujoco", "cantools", "canopen")
PURE = (
    "berthil.calibration",
    "berthil.calibration.procedure",
    "berthil.calibration.calibrate",
    "berthil.calibration.identify",
    "berthil.calibration.force_check",
    "berthil.calibration.plots",
    "berthil.control",
    "berthil.control.hold",
    "berthil.config",
    "berthil.drives",
    "berthil.clock",
    "berthil.errors",
    "berthil.model",
    "berthil.protocol",
    "berthil.telemetry.schemas",
    "berthil.telemetry.keys",
    "berthil.telemetry.wire",
)


@pytest.mark.parametrize("module", PURE)
def test_pure_modules_import_no_edge_library(module: str) -> None:
    code = f"import sys, {module}; print(','.join(m for m in {EDGE_MODULES!r} if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == "", f"{module} pulls in {out}"


def test_cli_help_imports_no_heavy_module() -> None:
    code = (
        "import sys; from berthil.cli.main import build_parser; build_parser(); "
        "print(','.join(m for m in ('numpy', 'pinocchio', 'mujoco', 'can', 'zenoh', 'rich') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == ""
