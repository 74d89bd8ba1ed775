"""``berthil monitor``: a live terminal view of a running controller (over Zenoh)."""

from __future__ import annotations

import argparse

from berthil.cli.common import add_zenoh_tool_options, load_config_from_args


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "monitor",
        help="live view of a running controller: joints, Cartesian error, forces, c,"
        " currents, drive health, late cycles",
    )
    add_zenoh_tool_options(p)
    p.add_argument("--json", action="store_true", help="one JSON object per refresh, for scripts")
    p.add_argument(
        "--rate-hz", type=float, default=10.0, metavar="HZ", help="refresh rate (default 10)"
    )
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N refreshes")
    p.add_argument(
        "--duration-s", type=float, default=None, metavar="S", help="stop after S seconds"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    import time
    from collections.abc import Callable
    from typing import Any

    from berthil.errors import ConfigError
    from berthil.log.record import no_controller_message, query_session, wait_for_controller
    from berthil.telemetry.keys import KeySpace
    from berthil.telemetry.monitor import MonitorState, late_threshold_s, render
    from berthil.telemetry.zsession import open_session, tool_config

    if not args.rate_hz > 0.0:
        raise ConfigError("--rate-hz", "rate_hz", f"must be > 0, got {args.rate_hz}")
    cfg = load_config_from_args(args)
    keys = KeySpace(args.robot or cfg.telemetry.robot)
    endpoints = list(args.connect) or list(cfg.telemetry.zenoh.listen)
    session = open_session(
        tool_config(cfg.telemetry.zenoh, connect=args.connect, config_path=args.zenoh_config),
        "berthil monitor",
    )
    try:
        if not wait_for_controller(session, keys, args.wait_s):
            msg = no_controller_message(keys, endpoints)
            if args.json:
                print(json.dumps({"error": "no_controller", "message": msg}))
            else:
                print(f"berthil monitor: {msg}", file=sys.stderr)
            return 1
        answer = query_session(session, keys, 2.0) or {}
        state = MonitorState(
            answer.get("session", {}).get("joint_names"),
            late_threshold_s=late_threshold_s(answer.get("config")),
        )
        handlers = {
            keys.control: state.on_control,
            keys.drives: state.on_drives,
            keys.truth: state.on_truth,
            keys.events: state.on_event,
        }

        def payload_of(handler: Callable[[bytes], None]) -> Callable[[Any], None]:
            return lambda sample: handler(bytes(sample.payload))

        subs = [session.declare_subscriber(k, payload_of(h)) for k, h in handlers.items()]

        def on_alive(sample: object) -> None:
            import zenoh

            if getattr(sample, "kind", None) == zenoh.SampleKind.DELETE:
                state.controller_left = True

        subs.append(session.liveliness().declare_subscriber(keys.alive, on_alive))
        period = 1.0 / args.rate_hz
        t_end = None if args.duration_s is None else time.monotonic() + args.duration_s
        n = 0

        def done() -> bool:
            return (
                state.controller_left
                or (args.count is not None and n >= args.count)
                or (t_end is not None and time.monotonic() >= t_end)
            )

        try:
            if args.json:
                while not done():
                    time.sleep(period)
                    state.update_rate()
                    print(json.dumps(state.snapshot()), flush=True)
                    n += 1
            else:
                from rich.live import Live

                with Live(render(state, keys.robot), refresh_per_second=args.rate_hz) as live:
                    while not done():
                        time.sleep(period)
                        state.update_rate()
                        live.update(render(state, keys.robot))
                        n += 1
        except KeyboardInterrupt:
            pass
        for sub in subs:
            sub.undeclare()
        if state.controller_left:
            print("berthil monitor: the controller stopped", file=sys.stderr)
    finally:
        session.close()
    return 0
