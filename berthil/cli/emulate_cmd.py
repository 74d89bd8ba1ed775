"""``berthil emulate``: the emulated BERT II arm on a CAN bus, for another process or tool.

Runs :class:`~berthil.emulator.runner.EmulatedArm` on ``bus.interface`` /
``bus.channel`` (e.g. ``--set bus.interface=socketcan --set bus.channel=vcan0``) until
``--duration-s`` is over, Ctrl-C or SIGTERM, then prints what happened on the bus.

On python-can's ``virtual`` interface (the default) no other process can reach the
arm, and the command says so. On ``berthil-tcp`` (``-c config/hardware/tcp_loopback.yaml``)
it hosts the bus's hub, so masters and tools in other processes join it, unless
``--join-hub`` (a hub already runs: ``berthil bus serve``).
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

POLL_S = 0.05
"""How often the command checks for the end of the run and the emulator thread [s]."""
IN_PROCESS_INTERFACES = frozenset({"virtual"})
"""python-can interfaces whose bus other processes cannot reach."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "emulate",
        help="run the emulated arm (drives, physics, faults) on the configured CAN bus",
    )
    add_config_options(p)
    add_duration_option(p)
    p.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default=None,
        help="override emulator.mode (lockstep: each SYNC advances the physics one period)",
    )
    p.add_argument(
        "--join-hub",
        action="store_true",
        help="berthil-tcp bus: join the hub already serving bus.channel (berthil bus serve)"
        " instead of hosting it",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from berthil.bus.tcp import INTERFACE as TCP_INTERFACE
    from berthil.bus.tcp_hub import host_hub
    from berthil.clock import MonotonicClock
    from berthil.emulator.runner import EmulatedArm
    from berthil.scheduling import RealtimePhase

    duration_s = checked_duration_s(args)
    cfg = load_config_from_args(args)
    clock = MonotonicClock()
    bus = cfg.bus
    if bus.interface in IN_PROCESS_INTERFACES:
        print(
            f"berthil emulate: note: bus.interface {bus.interface!r} lives in this process only:"
            " no other process can reach this arm. For a master or tool in another process"
            " use -c config/hardware/tcp_loopback.yaml (a TCP bus on 127.0.0.1), or -c"
            " config/hardware/socketcan_vcan0.yaml on a Linux host with vcan.",
            flush=True,
        )
    hub = None
    if bus.interface == TCP_INTERFACE and not args.join_hub:
        hub = host_hub(
            bus,
            on_event=lambda text: print(f"berthil emulate: {text}", flush=True),
            thread_priority=cfg.session.realtime_priority,
        )
        print(
            f"berthil emulate: hosting the {TCP_INTERFACE} bus on {hub.address}; other"
            f" processes join with the same -c profile, or can.Bus(interface={TCP_INTERFACE!r},"
            f" channel={str(hub.address)!r})",
            flush=True,
        )
    try:
        arm = EmulatedArm(cfg, mode=args.mode, clock=clock)
    except BaseException:
        if hub is not None:
            hub.close()
        raise
    interrupted = False
    # the hub and drive threads take turns at the GIL; no ~20 ms full garbage collection
    # while the drives answer SYNCs (each thread sets its own SCHED_FIFO priority)
    phase = RealtimePhase(
        priority=None,
        gil_switch_interval_s=cfg.session.gil_switch_interval_s,
        what="berthil emulate",
    )
    phase.enter()
    try:
        arm.start(thread_priority=cfg.session.realtime_priority)
        print(
            f"berthil emulate: {arm.mode} arm, nodes {list(bus.node_ids)}, period"
            f" {arm.period_s * 1e3:g} ms, on {bus.interface}:{bus.channel}"
            + (f" for {duration_s:g} s" if duration_s else " (Ctrl-C or SIGTERM stops)"),
            flush=True,
        )
        run_until(clock, duration_s, lambda: arm.running, POLL_S)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        stats = arm.stats()
        try:
            arm.close()
        finally:
            if hub is not None:
                hub.close()
            phase.exit()  # the process may go on (berthil.cli.main called in-process)
    f = stats.faults
    print(
        f"{'interrupted' if interrupted else 'done'}: {stats.cycles} SYNCs,"
        f" {stats.frames_received} frames received, {stats.frames_sent} sent,"
        f" {stats.unknown_frames} ignored; emulator time {stats.time_s:.3f} s,"
        f" simulated {stats.sim_time_s:.3f} s, {stats.overruns} overruns; faults:"
        f" {f.dropped} dropped, {f.delayed} delayed, {f.duplicated} duplicated,"
        f" {f.corrupted} corrupted, {f.events} events, {f.babbled} babbled"
    )
    return 0
