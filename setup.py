"""Build hook: compiles the lock-step cycle's per-frame modules with mypyc.

Everything else about the package is in pyproject.toml. The list of modules is
``berthil._native.NATIVE_MODULES`` (loaded here by path, without importing berthil).
The compiled extensions are optional: without a C compiler, or with
``BERTHIL_COMPILE=0`` in the environment, the build installs the pure-Python package,
which runs the same code interpreted. See README.md, "Compiled per-frame modules".
"""

from __future__ import annotations

import importlib.util
import os
import sys
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path
from types import ModuleType

from setuptools import Extension, setup

HERE = Path(__file__).resolve().parent


def _native() -> ModuleType:
    """berthil/_native.py, loaded by its path (berthil itself is not importable yet)."""
    spec = importlib.util.spec_from_file_location("_berthil_native", HERE / "berthil/_native.py")
    if spec is None or spec.loader is None:
        raise RuntimeError("berthil/_native.py not found")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # as an import would
    spec.loader.exec_module(module)
    return module


def _remove_extensions(native: ModuleType) -> None:
    """Delete the extensions an earlier in-place (editable) build left beside the sources,
    so a pure-Python build runs without the warning about them."""
    package = HERE / "berthil"
    for module in native.NATIVE_MODULES:
        for suffix in EXTENSION_SUFFIXES:
            native.source_path(module, package).with_suffix(suffix).unlink(missing_ok=True)
    for path in package.glob(native.GROUP_NAME.split(".")[-1] + "__mypyc*"):
        path.unlink()


def ext_modules() -> list[Extension]:
    native = _native()
    record = HERE / "berthil" / native.BUILD_RECORD
    record.unlink(missing_ok=True)
    if os.environ.get("BERTHIL_COMPILE", "1") == "0":
        print("berthil: BERTHIL_COMPILE=0, building the pure-Python package", file=sys.stderr)
        _remove_extensions(native)
        return []
    try:
        from mypyc.build import mypycify
    except ImportError as exc:
        print(f"berthil: mypyc not available ({exc}); pure-Python package", file=sys.stderr)
        _remove_extensions(native)
        return []
    package = HERE / "berthil"
    paths = [str(native.source_path(m, package).relative_to(HERE)) for m in native.NATIVE_MODULES]
    # Type-checked with pyproject.toml's [tool.mypy] settings; the build environment has
    # numpy, python-can and the YAML stubs (build-system.requires); other libraries are untyped
    # there (their objects are Python objects to the compiled code either way).
    extensions = mypycify(
        ["--ignore-missing-imports", *paths], opt_level="3", group_name=native.GROUP_NAME
    )
    for ext in extensions:
        ext.optional = True  # no compiler: the build goes on without it
    record.write_text(native.build_record_text(native.NATIVE_MODULES, package))
    return extensions


setup(ext_modules=ext_modules())
