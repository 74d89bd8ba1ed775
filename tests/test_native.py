"""The compiled per-frame modules (berthil._native): compiled or interpreted, never a mix,
and never an extension built from another source than the .py beside it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path

import pytest

from berthil import _native
from berthil._native import BUILD_RECORD, NATIVE_MODULES, PURE_ENV, decide, source_path

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def package(tmp_path: Path) -> Path:
    """A fake ``berthil`` folder: every listed module's .py, its extension beside it (an
    empty file: decide() only looks at files) and the build's record of the sources."""
    root = tmp_path / "berthil"
    for i, module in enumerate(NATIVE_MODULES):
        src = source_path(module, root)
        src.parent.mkdir(parents=True, exist_ok=True)
        src.write_text(f"VALUE = {i}\n")
        src.with_suffix(EXTENSION_SUFFIXES[0]).write_bytes(b"")
    (root / BUILD_RECORD).write_text(_native.build_record_text(NATIVE_MODULES, root))
    return root


def test_a_build_whose_sources_are_on_disk_runs_compiled(package: Path) -> None:
    decision = decide(NATIVE_MODULES, package, {})
    assert decision.compiled, decision
    assert decision.stale == ()


def test_a_source_changed_after_the_build_makes_every_module_interpreted(package: Path) -> None:
    changed = NATIVE_MODULES[1]
    source_path(changed, package).write_text("VALUE = 'edited'\n")
    decision = decide(NATIVE_MODULES, package, {})
    assert not decision.compiled
    assert decision.stale == (changed,)
    assert str(Path(*changed.split(".")).with_suffix(".py")) in decision.reason


def test_the_environment_can_ask_for_the_interpreted_modules(package: Path) -> None:
    assert not decide(NATIVE_MODULES, package, {PURE_ENV: "1"}).compiled
    assert PURE_ENV in decide(NATIVE_MODULES, package, {PURE_ENV: "1"}).reason
    assert decide(NATIVE_MODULES, package, {PURE_ENV: "0"}).compiled
    assert decide(NATIVE_MODULES, package, {PURE_ENV: ""}).compiled


def test_a_module_without_its_extension_makes_every_module_interpreted(package: Path) -> None:
    missing = NATIVE_MODULES[-1]
    source_path(missing, package).with_suffix(EXTENSION_SUFFIXES[0]).unlink()
    decision = decide(NATIVE_MODULES, package, {})
    assert not decision.compiled
    assert decision.stale == (missing,)


@pytest.mark.parametrize("record", [None, "SOURCE_SHA256 = [", "SOURCE_SHA256 = 3\n", "x = 1\n"])
def test_no_readable_record_of_the_build_counts_as_every_source_changed(
    package: Path, record: str | None
) -> None:
    if record is None:
        (package / BUILD_RECORD).unlink()
    else:
        (package / BUILD_RECORD).write_text(record)
    decision = decide(NATIVE_MODULES, package, {})
    assert not decision.compiled
    assert decision.stale == NATIVE_MODULES


def test_a_package_without_extensions_is_interpreted_without_a_warning(package: Path) -> None:
    for module in NATIVE_MODULES:
        source_path(module, package).with_suffix(EXTENSION_SUFFIXES[0]).unlink()
    decision = decide(NATIVE_MODULES, package, {})
    assert not decision.compiled
    assert decision.stale == ()
    assert not decision.extensions  # nothing for an interpreted run to step around


def _loaded_in_child(env_extra: dict[str, str]) -> tuple[bool, dict[str, str]]:
    env = {**os.environ, **env_extra}
    code = (
        "import json, berthil.session, berthil._native as n; "
        "print(json.dumps([n.status().compiled, n.loaded_from()]))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, cwd=REPO
    )
    compiled, files = json.loads(out.stdout.strip().splitlines()[-1])
    return compiled, files


def test_the_interpreted_modules_are_what_runs_when_asked_for() -> None:
    compiled, files = _loaded_in_child({PURE_ENV: "1"})
    assert not compiled
    assert set(files) == set(NATIVE_MODULES)  # every one is imported by a session
    assert all(f.endswith(".py") for f in files.values()), files


def test_what_runs_is_what_the_decision_says_every_module_alike() -> None:
    compiled, files = _loaded_in_child({PURE_ENV: ""})
    assert set(files) == set(NATIVE_MODULES)
    extension = [not f.endswith(".py") for f in files.values()]
    assert extension == [compiled] * len(extension), files
