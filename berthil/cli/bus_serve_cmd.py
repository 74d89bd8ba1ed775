"""``berthil bus serve``: a hub alone for the cross-process ``berthil-tcp`` bus.

``berthil emulate`` on a ``berthil-tcp`` bus hosts its hub itself; this command is for
setups without it in the middle (two tools on one bus, an emulator started later, a
master that outlives emulator restarts). Every process then connects to it with
``can.Bus(interface="berthil-tcp", channel=...)`` or the same ``-c`` profile.
"""

from __future__ import annotations

import argparse

from berthil.cli.common import (
    add_config_options,
    add_duration_option,
    checked_duration_s,
    load_config_from_args,
    run_until,
)

POLL_S = 0.1
"""How often the command checks for the end of the run [s]."""


def register_serve(bsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    serve = bsub.add_parser(
        "serve",
        help="run the hub of a berthil-tcp bus (bus.interface=berthil-tcp) until Ctrl-C",
    )
    add_config_options(serve)
    add_duration_option(serve)
    serve.set_defaults(func=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    from berthil.bus.tcp_hub import host_hub
    from berthil.clock import MonotonicClock

    duration_s = checked_duration_s(args)
    cfg = load_config_from_args(args)
    clock = MonotonicClock()
    hub = host_hub(cfg.bus, on_event=lambda text: print(text, flush=True))
    print(
        f"berthil bus serve: serving the berthil-tcp bus on {hub.address}"
        + (f" for {duration_s:g} s" if duration_s else " (Ctrl-C stops)"),
        flush=True,
    )
    interrupted = False
    try:
        run_until(clock, duration_s, lambda: hub.running, POLL_S)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        hub.close()
    print(
        f"{'interrupted' if interrupted else 'done'}: {hub.peers_seen} peers joined,"
        f" {hub.bytes_forwarded:,} bytes of frames forwarded"
    )
    if hub.error is not None:
        raise hub.error
    return 0
