"""Options shared by subcommands: the config layers and ``--set`` overrides."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from types import FrameType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable

    from berthil.clock import Clock
    from berthil.config import BerthilConfig


def add_config_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "-c",
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="YAML file layered on config/default.yaml (repeatable, later files win)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override one value, e.g. --set controller.reference.stiffness_n_per_m[1]=30",
    )


def load_config_from_args(args: argparse.Namespace) -> BerthilConfig:
    from berthil.config import load_config

    return load_config(args.config, args.overrides)


def add_zenoh_tool_options(parser: argparse.ArgumentParser) -> None:
    """Options of the tools that watch a controller over Zenoh (monitor, record)."""
    add_config_options(parser)
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint of the controller (default: telemetry.zenoh.listen, i.e."
        " tcp/127.0.0.1:7447); repeatable",
    )
    parser.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="a zenoh JSON5 config for this tool (multi-host: config/zenoh/client.json5)",
    )
    parser.add_argument(
        "--robot", default=None, help="robot name of the key space (default: telemetry.robot)"
    )
    parser.add_argument(
        "--wait-s",
        type=float,
        default=0.0,
        metavar="S",
        help="wait up to S seconds for a controller to appear (default: do not wait)",
    )


def add_duration_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration-s",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds of wall-clock time (default: until Ctrl-C)",
    )


def checked_duration_s(args: argparse.Namespace) -> float | None:
    """``--duration-s`` of a command that runs until then or Ctrl-C (None: until Ctrl-C).

    Raises:
        ConfigError: not above 0.
    """
    from berthil.errors import ConfigError

    duration_s: float | None = args.duration_s
    if duration_s is not None and not duration_s > 0.0:
        raise ConfigError("--duration-s", "duration_s", f"must be > 0, got {duration_s}")
    return duration_s


def run_until(
    clock: Clock, duration_s: float | None, running: Callable[[], bool], poll_s: float
) -> None:
    """Sleep until ``duration_s`` has passed (None: for ever) or ``running()`` turns false,
    looking every ``poll_s``; Ctrl-C (KeyboardInterrupt) is the caller's."""
    t_end = None if duration_s is None else clock.now_s() + duration_s
    while t_end is None or clock.now_s() < t_end:
        wake = clock.now_s() + poll_s
        clock.sleep_until(wake if t_end is None else min(wake, t_end))
        if not running():
            break


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that every ``finally`` and clean
    stop a command has for Ctrl-C also runs for ``kill`` (and a service manager's stop)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


REDELIVER_S = 0.02
"""A signal that arrives during an import is delivered again this much later [s]."""


def importing(frame: FrameType | None) -> bool:
    """Whether ``frame`` runs inside an import (a module's top-level code, or the import
    machinery itself)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def terminate_like_interrupt() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`Terminated` in the main thread (as Ctrl-C raises
    KeyboardInterrupt); the previous handlers come back afterwards. A command that installs
    its own handlers (``berthil run``'s clean stop) overrides them while they are in.

    Ctrl-C and SIGTERM that arrive while a module is being imported (the heavy ones load
    for seconds at start-up) are delivered again :data:`REDELIVER_S` later, until the
    import is over: raised inside an import, the exception can leave a C extension half
    initialised, and the import then fails with its own error and a traceback instead
    (numpy: "Importing the numpy C-extensions failed")."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        if importing(frame):
            timer = threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum))
            timer.daemon = True
            timer.start()
            return
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(signum)

    previous_term = signal.signal(signal.SIGTERM, handler)
    previous_int = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)
