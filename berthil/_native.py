"""Which of berthil's modules run compiled (mypyc), and the pure-Python fallback.

The lock-step cycle spends most of its time in the interpreter's per-operation cost on
the per-frame paths at both ends of the bus (see BENCHMARKS.md). ``pip install``
therefore compiles the modules in :data:`NATIVE_MODULES` with mypyc (``setup.py``),
when a C compiler is there. mypyc compiles this same Python source to a C extension:
there is one source, and it behaves the same both ways (the test suite runs both,
``.ci/run``).

The extension sits beside its ``.py`` and Python imports it first. So that an edit to a
``.py`` is never hidden by an extension built from an older version of it, the build
writes the SHA-256 of every compiled source into ``berthil/_native_build.py``, and
:func:`install` (called by ``berthil/__init__.py`` before anything else is imported)
compares them with the sources on disk. If any differs, or the environment sets
``BERTHIL_PURE_PYTHON=1``, every module of the list is imported from its ``.py``
(all or none: a mix is never run), with a warning naming the changed files when they
are the reason. ``pip install -e .`` again rebuilds.

This module is loaded by path from ``setup.py`` too (the list is kept once, here): it
imports nothing from berthil.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import NamedTuple

NATIVE_MODULES: tuple[str, ...] = (
    "berthil.protocol.crc",
    "berthil.protocol.codec",
    "berthil.bus.virtual",
    "berthil.driver.receive",
    "berthil.driver.client",
    "berthil.emulator.drive",
)
"""The modules ``setup.py`` compiles: the per-frame code of the lock-step cycle, both ends."""

GROUP_NAME = "berthil.native"
"""mypyc's group: the shared library ``berthil/native__mypyc*.so`` that holds them."""

PURE_ENV = "BERTHIL_PURE_PYTHON"
"""Set to ``1`` to run every module of :data:`NATIVE_MODULES` from its ``.py``."""

BUILD_RECORD = "_native_build.py"
"""Written by the build beside this file: ``SOURCE_SHA256 = {module: hex digest}``."""

_PACKAGE_DIR = Path(__file__).resolve().parent


class StaleNativeBuildWarning(UserWarning):
    """The compiled modules were built from other sources than the ones on disk."""


def source_path(module: str, package_dir: Path = _PACKAGE_DIR) -> Path:
    """The ``.py`` file of ``module`` (a name of :data:`NATIVE_MODULES`)."""
    parts = module.split(".")
    if parts[0] != "berthil" or len(parts) < 2:
        raise ValueError(f"not a berthil module: {module!r}")
    return package_dir.joinpath(*parts[1:]).with_suffix(".py")


def source_digest(path: Path) -> str:
    """SHA-256 of a source file's bytes (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def digests(modules: Sequence[str], package_dir: Path = _PACKAGE_DIR) -> dict[str, str]:
    """``{module: SHA-256 of its .py}`` for ``modules``."""
    return {m: source_digest(source_path(m, package_dir)) for m in modules}


def changed_sources(
    recorded: Mapping[str, str], modules: Sequence[str], package_dir: Path = _PACKAGE_DIR
) -> list[str]:
    """The modules whose ``.py`` differs from the digest recorded at the build (a module
    missing from ``recorded``, or whose source is gone, counts as changed)."""
    changed = []
    for module in modules:
        path = source_path(module, package_dir)
        want = recorded.get(module)
        if want is None or not path.is_file() or source_digest(path) != want:
            changed.append(module)
    return changed


def _compiled(module: str, package_dir: Path = _PACKAGE_DIR) -> Path | None:
    """The extension file built for ``module`` beside its ``.py``, if there is one."""
    src = source_path(module, package_dir)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = src.with_suffix(suffix)
        if candidate.is_file():
            return candidate
    return None


class _SourceFirst(importlib.abc.MetaPathFinder):
    """Imports the listed modules from their ``.py`` although an extension is beside it."""

    def __init__(self, paths: Mapping[str, Path]) -> None:
        self.paths = dict(paths)

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        src = self.paths.get(fullname)
        if src is None:
            return None
        return importlib.util.spec_from_file_location(fullname, src)


class Decision(NamedTuple):
    """What :func:`decide` found."""

    compiled: bool
    """True: import the extensions; False: every module of the list from its ``.py``."""
    reason: str
    """Why, in words (``berthil --version``, the benchmarks' machine line)."""
    stale: tuple[str, ...] = ()
    """Modules whose ``.py`` is not the source their extension was built from (or that
    have no extension while others have one); a warning names them."""
    extensions: bool = True
    """Some module of the list has an extension beside its ``.py`` (which an interpreted
    run must then step around)."""


def decide(
    modules: Sequence[str] = NATIVE_MODULES,
    package_dir: Path = _PACKAGE_DIR,
    environ: Mapping[str, str] = os.environ,
) -> Decision:
    """Compiled or interpreted, from the files on disk and the environment (no import)."""
    built = [m for m in modules if _compiled(m, package_dir) is not None]
    if not built:
        return Decision(
            False, "no compiled modules (built without mypyc or a C compiler)", extensions=False
        )
    flag = environ.get(PURE_ENV, "")
    if flag not in ("", "0"):
        return Decision(False, f"{PURE_ENV}={flag}")
    recorded = _recorded_digests(package_dir / BUILD_RECORD)
    stale = set(changed_sources(recorded, modules, package_dir))
    stale |= set(modules) - set(built)
    if stale:
        ordered = tuple(m for m in modules if m in stale)
        files = ", ".join(_relative(m, package_dir) for m in ordered)
        return Decision(False, f"sources differ from the compiled build: {files}", ordered)
    return Decision(True, f"mypyc, {len(built)} modules")


def _relative(module: str, package_dir: Path) -> str:
    return str(source_path(module, package_dir).relative_to(package_dir.parent))


_decision: Decision | None = None


def install() -> Decision:
    """Apply :func:`decide` once, before any module of the list is imported (called by
    ``berthil/__init__.py``); see the module docstring."""
    global _decision
    if _decision is not None:
        return _decision
    decision = _decision = decide()
    if decision.compiled:
        return decision
    if decision.stale:
        files = ", ".join(_relative(m, _PACKAGE_DIR) for m in decision.stale)
        warnings.warn(
            f"berthil: {files} changed since the compiled modules were built (or was not "
            f"compiled); running all of {', '.join(NATIVE_MODULES)} interpreted. "
            "Rebuild: pip install -e .",
            StaleNativeBuildWarning,
            stacklevel=3,
        )
    if decision.extensions:
        sys.meta_path.insert(0, _SourceFirst({m: source_path(m) for m in NATIVE_MODULES}))
    return decision


def _recorded_digests(record: Path) -> dict[str, str]:
    """The digests a build wrote (``{}`` when there is no record or it is unreadable)."""
    if not record.is_file():
        return {}
    try:
        tree = ast.parse(record.read_text(encoding="utf-8"), str(record))
        for node in tree.body:
            if isinstance(node, ast.Assign) and [getattr(t, "id", None) for t in node.targets] == [
                "SOURCE_SHA256"
            ]:
                value = ast.literal_eval(node.value)
                if isinstance(value, dict):
                    return {str(k): str(v) for k, v in value.items()}
    except (OSError, SyntaxError, ValueError):
        pass
    return {}  # unreadable: every module counts as changed


def status() -> Decision:
    """What :func:`install` decided (:func:`decide` if it has not run)."""
    return _decision if _decision is not None else decide()


def loaded_from() -> dict[str, str]:
    """``{module: file it was imported from}`` for the listed modules imported so far."""
    return {
        m: str(getattr(sys.modules[m], "__file__", "")) for m in NATIVE_MODULES if m in sys.modules
    }


def build_record_text(modules: Sequence[str], package_dir: Path = _PACKAGE_DIR) -> str:
    """The text of ``_native_build.py`` for a build of ``modules`` (used by ``setup.py``)."""
    lines = [
        '"""Written by setup.py when it compiled these modules with mypyc; not tracked."""',
        "",
        "SOURCE_SHA256 = {",
        *(f"    {m!r}: {d!r}," for m, d in digests(modules, package_dir).items()),
        "}",
        "",
    ]
    return "\n".join(lines)
