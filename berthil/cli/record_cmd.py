"""``berthil record``: subscribe to a running controller over Zenoh and write its MCAP log."""

from __future__ import annotations

import argparse
from pathlib import Path

from berthil.cli.common import add_zenoh_tool_options, load_config_from_args


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "record",
        help="record a running controller's telemetry (over Zenoh) into an MCAP session log",
    )
    add_zenoh_tool_options(p)
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        metavar="FILE",
        help="the MCAP file (default: <log.folder>/<UTC time>_<robot>_record.mcap)",
    )
    p.add_argument(
        "--duration-s",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: when the controller stops, or Ctrl-C)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from berthil.log.record import (
        ZenohRecorder,
        default_record_path,
        no_controller_message,
        query_session,
        wait_for_controller,
    )
    from berthil.telemetry.keys import KeySpace
    from berthil.telemetry.zsession import open_session, tool_config

    cfg = load_config_from_args(args)
    keys = KeySpace(args.robot or cfg.telemetry.robot)
    zcfg = tool_config(cfg.telemetry.zenoh, connect=args.connect, config_path=args.zenoh_config)
    endpoints = list(args.connect) or list(cfg.telemetry.zenoh.listen)
    session = open_session(zcfg, "berthil record")
    try:
        if not wait_for_controller(session, keys, args.wait_s):
            print(f"berthil record: {no_controller_message(keys, endpoints)}")
            return 1
        answer = query_session(session, keys, 5.0) or {}
        path = args.output or default_record_path(cfg, keys.robot)
        recorder = ZenohRecorder(session, cfg, keys, path, answer)
        print(f"recording {keys.all} to {path}", flush=True)
        t_end = None if args.duration_s is None else time.monotonic() + args.duration_s
        try:
            stats = recorder.run(lambda: t_end is not None and time.monotonic() >= t_end)
        except KeyboardInterrupt:
            stats = recorder.stats
        why = "the controller stopped" if stats.controller_left else "done"
        print(f"{why}: {stats.messages:,} messages and {stats.frames:,} CAN frames in {path}")
    finally:
        session.close()
    return 0
