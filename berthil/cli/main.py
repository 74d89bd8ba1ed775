"""``berthil``: the command-line entry point.

Only argparse is imported here, so ``berthil --help`` answers at once; each
subcommand imports numpy, pinocchio, MuJoCo, python-can or zenoh when it runs.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

from berthil.cli import (
    bus_cmd,
    calibrate_cmd,
    config_cmd,
    emulate_cmd,
    identify_cmd,
    log_cmd,
    model_cmd,
    monitor_cmd,
    record_cmd,
    report_cmd,
    run_cmd,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="berthil",
        description="Hardware-in-the-loop bridge for the BERT II arm: CAN drivers, "
        "MuJoCo drive emulator, adaptive compliance controller.",
    )
    parser.add_argument(
        "--version", action="version", version=_version(), help="version and build, then exit"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    run_cmd.register(sub)
    model_cmd.register(sub)
    config_cmd.register(sub)
    bus_cmd.register(sub)
    emulate_cmd.register(sub)
    calibrate_cmd.register(sub)
    identify_cmd.register(sub)
    log_cmd.register(sub)
    record_cmd.register(sub)
    monitor_cmd.register(sub)
    report_cmd.register(sub)
    return parser


def _version() -> str:
    """``berthil 0.1.0 (per-frame modules compiled: mypyc, 6 modules)`` or ``interpreted``."""
    from berthil import __version__, _native

    decision = _native.status()
    mode = "compiled" if decision.compiled else "interpreted"
    return f"berthil {__version__} (per-frame modules {mode}: {decision.reason})"


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand. A refused config, path or state exits 2 with one line; Ctrl-C
    or SIGTERM that the command does not handle itself (e.g. during start-up) unwinds it
    like Ctrl-C and exits 130 / 143 with one line, no traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from berthil.cli.common import Terminated, terminate_like_interrupt
    from berthil.errors import BerthilError

    try:
        with terminate_like_interrupt():
            code: int = args.func(args)
    except BerthilError as exc:
        print(f"berthil: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
        print(f"berthil: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + signum
    return code


if __name__ == "__main__":
    sys.exit(main())
