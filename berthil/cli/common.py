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
