"""``berthil log info|recover``: summarise a session log, rewrite a truncated one."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("log", help="MCAP session logs: summary, recovery of a truncated file")
    lsub = p.add_subparsers(dest="log_command", metavar="COMMAND", required=True)
    info = lsub.add_parser("info", help="topics, schemas, counts, duration, metadata, attachments")
    info.add_argument("file", type=Path, metavar="FILE")
    info.set_defaults(func=run_info)
    rec = lsub.add_parser(
        "recover", help="rewrite a truncated log (a killed writer) into a valid MCAP file"
    )
    rec.add_argument("file", type=Path, metavar="FILE")
    rec.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        metavar="OUT",
        help="output file (default: FILE with '.recovered.mcap')",
    )
    rec.set_defaults(func=run_recover)


def run_info(args: argparse.Namespace) -> int:
    from berthil.log.read import format_summary, summarize
    from berthil.log.recover import LogError

    if not args.file.is_file():
        raise LogError(f"{args.file}: no such file")
    print(format_summary(summarize(args.file)))
    return 0


def run_recover(args: argparse.Namespace) -> int:
    from berthil.log.recover import LogError, recover

    if not args.file.is_file():
        raise LogError(f"{args.file}: no such file")
    out = args.output or args.file.with_suffix(".recovered.mcap")
    r = recover(args.file, out)
    last = "" if r.last_log_time_ns is None else f", last message at log time {r.last_log_time_ns}"
    print(
        f"{'complete' if r.complete else 'recovered'}: {r.messages:,} messages,"
        f" {r.attachments} attachments, {r.metadata} metadata records{last}"
        f" (reading stopped at: {r.stopped_at})"
    )
    print(f"wrote {r.output}")
    return 0
