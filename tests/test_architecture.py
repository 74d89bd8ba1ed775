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
    "berthil.control",
    "berthil.control.antiwindup",
    "berthil.control.law",
    "berthil.control.path",
    "berthil.control.posture",
    "berthil.control.reference_model",
    "berthil.control.trajectory",
    "berthil.telemetry.schemas",
    "berthil.telemetry.keys",
    "berthil.telemetry.wire",
)


def _loaded_by(imports: str, prefixes: tuple[str, ...]) -> str:
    """The modules starting with ``prefixes`` that ``import {imports}`` loads, in a fresh
    interpreter (comma-separated, empty when none)."""
    code = (
        f"import sys, {imports}; "
        f"print(','.join(m for m in sys.modules if m.startswith({prefixes!r})))"
    )
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()


@pytest.mark.parametrize("module", PURE)
def test_pure_modules_import_no_edge_library(module: str) -> None:
    out = _loaded_by(module, tuple(f"{m}" for m in EDGE_MODULES))
    assert not [m for m in out.split(",") if m.split(".")[0] in EDGE_MODULES], (
        f"{module} pulls in {out}"
    )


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


# The two ends of the bus and the layer below them (STYLE.md: canopen's LocalNode and
# RemoteNode over one object dictionary; python-can's one bus for every backend).
LAYERS = {
    "berthil.emulator": ("berthil.driver", "berthil.session"),  # the device side
    "berthil.driver": ("berthil.emulator", "berthil.session"),  # the master side
    "berthil.bus": ("berthil.driver", "berthil.emulator", "berthil.session"),
    "berthil.protocol": ("berthil.bus", "berthil.driver", "berthil.emulator", "berthil.session"),
}


def _imported_modules(package: str) -> dict[str, set[str]]:
    """Every module each file of ``package`` imports, at any depth of its code."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / package.replace(".", "/")
    found: dict[str, set[str]] = {}
    for path in sorted(root.rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(node.module)
        found[str(path.relative_to(root.parents[1]))] = names
    return found


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_each_end_of_the_bus_imports_nothing_of_the_other(package: str) -> None:
    forbidden = LAYERS[package]
    bad = {
        path: sorted(n for n in names if n.startswith(forbidden))
        for path, names in _imported_modules(package).items()
        if any(n.startswith(forbidden) for n in names)
    }
    assert not bad, f"{package} imports {forbidden}: {bad}"


def test_importing_the_emulator_and_its_plugin_loads_no_master_module() -> None:
    imports = "berthil.emulator.runner, berthil.emulator.plugin, berthil.emulator.node"
    assert _loaded_by(imports, ("berthil.driver", "berthil.session")) == ""
