"""Options shared by subcommands: the config layers and ``--set`` overrides."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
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
