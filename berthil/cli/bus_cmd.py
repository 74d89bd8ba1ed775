"""``berthil bus load|info|serve``: the bus-load arithmetic, the resolved bus layout, a TCP hub."""

from __future__ import annotations

import argparse

from berthil.cli import bus_serve_cmd
from berthil.cli.common import add_config_options, load_config_from_args


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("bus", help="the CAN bus: load arithmetic, interface and COB-IDs")
    bsub = p.add_subparsers(dest="bus_command", metavar="COMMAND", required=True)
    load = bsub.add_parser(
        "load",
        help="bus load of the configured cycle; warns above 50%%, refuses above 80%% (exit 2)"
        " unless bus.accept_overload",
    )
    add_config_options(load)
    load.set_defaults(func=run_load)
    info = bsub.add_parser(
        "info", help="interface and channel as resolved, node ids, COB-ID table, timeouts"
    )
    add_config_options(info)
    info.set_defaults(func=run_info)
    bus_serve_cmd.register_serve(bsub)


def run_load(args: argparse.Namespace) -> int:
    from berthil.bus.factory import BUS_LOAD_WARN_ABOVE, configured_bus_load

    cfg = load_config_from_args(args)
    # Raises BusLoadError (exit 2, the message carries the arithmetic) above 80 %.
    report, warnings = configured_bus_load(cfg.bus)
    print(report.report())
    for warning in warnings:
        print(f"warning: {warning}")
    if not warnings:
        print(f"ok: worst-case load {report.load_worst:.1%} is at most {BUS_LOAD_WARN_ABOVE:.0%}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    from berthil.bus.factory import resolve_bus_kwargs
    from berthil.drives import DriveSet
    from berthil.paths import resolve
    from berthil.protocol import ids

    cfg = load_config_from_args(args)
    bus, drv = cfg.bus, cfg.driver
    kwargs = resolve_bus_kwargs(bus)
    drives = DriveSet.load(resolve(cfg.drives.params_path))
    names = dict(zip(drives.node_ids, drives.joint_names, strict=True))

    def source(key: str) -> str:
        return "berthil config" if getattr(bus, key) is not None else "python-can config"

    period_ms = 1000.0 / bus.control_rate_hz
    lines = [
        f"interface  {kwargs.get('interface')!s:<12} (from {source('interface')})",
        f"channel    {kwargs.get('channel')!s:<12} (from {source('channel')})",
        f"bit rate   {bus.bitrate_bit_per_s:,} bit/s (nominal; SocketCAN: set by ip link)",
        f"cycle      {bus.control_rate_hz:g} Hz = {period_ms:g} ms per SYNC;"
        f" TPDO2 every {bus.tpdo2_every_n_syncs} SYNC",
        f"heartbeat  producer {bus.heartbeat_producer_time_ms} ms,"
        f" consumer {bus.heartbeat_consumer_time_ms} ms",
        f"driver     feedback timeout {drv.feedback_timeout_for(period_ms / 1000.0) * 1000:g} ms,"
        " fault after"
        f" {drv.max_missed_cycles} missed cycles, command watchdog"
        f" {drv.command_watchdog_time_ms} ms, enable timeout {drv.enable_timeout_s:g} s",
        f"filters    {len(kwargs['can_filters'] or [])} exact 11-bit ids (drive to master)",
        "",
        f"NMT 0x{ids.COB_ID_NMT:03X}   SYNC 0x{ids.COB_ID_SYNC:03X}   (master to all drives)",
        "",
        f"{'node':>4}  {'joint':<20}{'EMCY':>6}{'TPDO1':>7}{'RPDO1':>7}{'TPDO2':>7}"
        f"{'SDO tx':>8}{'SDO rx':>8}{'heartbeat':>11}",
    ]
    for node_id in bus.node_ids:
        cob_ids = (
            ids.cob_id_emcy(node_id),
            ids.cob_id_feedback_fast(node_id),
            ids.cob_id_command(node_id),
            ids.cob_id_feedback_slow(node_id),
            ids.cob_id_sdo_response(node_id),
            ids.cob_id_sdo_request(node_id),
            ids.cob_id_heartbeat(node_id),
        )
        widths = (6, 7, 7, 7, 8, 8, 11)
        row = "".join(f"{f'0x{c:03X}':>{w}}" for c, w in zip(cob_ids, widths, strict=True))
        lines.append(f"{node_id:>4}  {names.get(node_id, '?'):<20}{row}")
    lines.append(
        "(TPDO = drive to master, RPDO = master to drive; SDO tx = drive's response,"
        " SDO rx = master's request)"
    )
    print("\n".join(lines))
    return 0
