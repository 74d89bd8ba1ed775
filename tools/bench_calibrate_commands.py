"""Benchmark: wall time of ``berthil calibrate && berthil identify`` against the emulator.

Each repeat runs both commands as a user would (``python -m berthil``, a fresh
process each, default config: the in-process emulator in lock-step, default poses,
weights and excitation), into a temporary results folder, and times each command
from start to exit. Issue 9's target: both together within 60 s. ``--keep DIR`` copies
the last repeat's result files and PNGs (and the commands' output) into DIR, e.g.
``docs/calibration`` for the README.

    python tools/bench_calibrate_commands.py --repeats 3
    python tools/bench_calibrate_commands.py --repeats 3 --write --keep docs/calibration
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import bench_main, machine_line

from berthil.paths import REPO_ROOT

COMMANDS = ("calibrate", "identify")
TARGET_S = 60.0


def _run(command: str, results: Path, extra: list[str]) -> tuple[float, str]:
    argv = [sys.executable, "-m", "berthil", command]
    argv += ["--set", f"calibration.results_dir={results}", *extra]
    t0 = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, cwd=REPO_ROOT, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"berthil {command} failed ({done.returncode}):\n{done.stderr}")
    return wall, done.stdout


def run(iterations: int, repeats: int, args: argparse.Namespace) -> str:
    del iterations  # one run of each command per repeat
    extra = [x for s in args.set for x in ("--set", s)]
    walls: dict[str, list[float]] = {c: [] for c in (*COMMANDS, "together")}
    outputs: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp)
        for _ in range(repeats):
            total = 0.0
            for command in COMMANDS:
                wall, outputs[command] = _run(command, results, extra)
                walls[command].append(wall)
                total += wall
            walls["together"].append(total)
        if args.keep is not None:
            keep = Path(args.keep)
            keep.mkdir(parents=True, exist_ok=True)
            for f in results.iterdir():
                shutil.copy2(f, keep / f.name)
            for command, text in outputs.items():
                (keep / f"{command}_output.txt").write_text(text.replace(tmp, "results"))
    lines = [
        f"Each repeat runs `berthil calibrate` then `berthil identify` as fresh processes"
        f" (`python -m berthil`, default config{', ' + ' '.join(extra) if extra else ''}:"
        f" the in-process emulator in lock-step) and times each from start to exit;"
        f" {repeats} repeats; median and min-max. Target (issue 9): together <="
        f" {TARGET_S:g} s.",
        "",
        "| command | median [s] | min-max [s] |",
        "|---|---:|---:|",
    ]
    for name, xs in walls.items():
        label = "both, together" if name == "together" else f"berthil {name}"
        lines.append(f"| {label} | {statistics.median(xs):.1f} | {min(xs):.1f}-{max(xs):.1f} |")
    lines += ["", machine_line("numpy", "mujoco", "pin", "python-can")]
    return "\n".join(lines)


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    parser.add_argument("--keep", default=None, metavar="DIR", help="copy the last results here")


if __name__ == "__main__":
    raise SystemExit(
        bench_main(
            name="bench_calibrate_commands",
            title="berthil calibrate && berthil identify (tools/bench_calibrate_commands.py)",
            doc=__doc__,
            run=run,
            default_iterations=1,
            add_arguments=_options,
        )
    )
