"""What every benchmark under tools/ shares: the command line and its section in BENCHMARKS.md.

Each benchmark owns one section of BENCHMARKS.md between ``<!-- NAME -->`` and
``<!-- /NAME -->``; ``--write`` replaces that section and leaves the rest alone.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path

from berthil.paths import REPO_ROOT

DEFAULT_OUTPUT = REPO_ROOT / "BENCHMARKS.md"


def cpu_model() -> str:
    """The processor's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_line(*packages: str) -> str:
    """One line naming the machine, Python, the given packages' versions, the time and the
    machine's load (1-minute load average when the line is written: other work shares
    the cores)."""
    versions = "".join(f", {name} {version(name)}" for name in packages)
    try:
        load = f", load average {os.getloadavg()[0]:.2f}"
    except OSError:
        load = ""
    return (
        f"Machine: {cpu_model()}, {os.cpu_count()} CPUs, {platform.platform()}; "
        f"{platform.python_implementation()} {platform.python_version()}{versions}; "
        f"{build_line()}; "
        f"run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}{load}."
    )


def build_line() -> str:
    """How berthil's per-frame modules run in this process (berthil._native)."""
    from berthil import _native

    decision = _native.status()
    mode = "compiled" if decision.compiled else "interpreted"
    return f"berthil per-frame modules {mode} ({decision.reason})"


def write_section(path: Path, name: str, title: str, body: str) -> None:
    """Put ``body`` under ``title`` between the markers of ``name`` in ``path``."""
    begin_mark, end_mark = f"<!-- {name} -->", f"<!-- /{name} -->"
    section = f"{begin_mark}\n## {title}\n\n{body}\n{end_mark}"
    if not path.exists():
        path.write_text(f"# Benchmarks\n\n{section}\n")
        return
    text = path.read_text()
    begin, end = text.find(begin_mark), text.find(end_mark)
    if begin >= 0 and end > begin:
        text = text[:begin] + section + text[end + len(end_mark) :]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    path.write_text(text)


def bench_main(
    *,
    name: str,
    title: str,
    doc: str | None,
    run: Callable[..., str],
    default_iterations: int,
    default_repeats: int = 7,
    argv: list[str] | None = None,
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
    section: Callable[[argparse.Namespace], tuple[str, str]] | None = None,
) -> int:
    """Parse ``--iterations --repeats --write --output``, run, print, and write if asked.

    With ``add_arguments`` the tool adds its own options and ``run`` is called as
    ``run(iterations, repeats, args)`` (the parsed namespace); else ``run(iterations,
    repeats)``. ``section(args)`` gives ``(name, title)`` of the section to write when
    they depend on the options (one section per mode of the tool).
    """
    parser = argparse.ArgumentParser(description=(doc or "").split("\n\n")[0])
    parser.add_argument(
        "--iterations", type=int, default=default_iterations, help="cycles per repeat"
    )
    parser.add_argument("--repeats", type=int, default=default_repeats, help="repeats per variant")
    parser.add_argument("--write", action="store_true", help="update the section in BENCHMARKS.md")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help="file for --write")
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(argv)
    if args.iterations < 1 or args.repeats < 1:
        parser.error("--iterations and --repeats must be >= 1")
    if add_arguments is not None:
        body = run(args.iterations, args.repeats, args)
    else:
        body = run(args.iterations, args.repeats)
    print(body)
    if args.write:
        if section is not None:
            name, title = section(args)
        write_section(args.output, name, title, body)
        print(f"\nwrote {args.output}", file=sys.stderr)
    return 0
