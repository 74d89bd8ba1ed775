"""``berthil config show|check``: the merged configuration, validated."""

from __future__ import annotations

import argparse

from berthil.cli.common import add_config_options, load_config_from_args


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("config", help="show or check the layered configuration")
    csub = p.add_subparsers(dest="config_command", metavar="COMMAND", required=True)
    show = csub.add_parser("show", help="print the merged, validated config as YAML")
    add_config_options(show)
    show.set_defaults(func=run_show)
    check = csub.add_parser("check", help="validate the config and say so")
    add_config_options(check)
    check.set_defaults(func=run_check)


def run_show(args: argparse.Namespace) -> int:
    import yaml

    from berthil.config import to_plain

    cfg = load_config_from_args(args)
    print(yaml.safe_dump(to_plain(cfg), sort_keys=False), end="")
    return 0


def run_check(args: argparse.Namespace) -> int:
    """Validate the layers, then give the bus-load verdict the drive client would give
    and check the reference path against the joint limits as the controller would.

    Exits 2 (through :class:`~berthil.errors.BusLoadError`, with the arithmetic) when the
    configured cycle would load the bus above 80 % and ``bus.accept_overload`` is false,
    and (through :class:`~berthil.control.path.PathCheckError`, naming the joint and the
    time) when the trajectory would bring a joint within ``path_margin_deg`` of a limit,
    so that ``config check`` never says OK for a config the client or the controller
    refuses.
    """
    import math

    from berthil.bus.factory import configured_bus_load
    from berthil.control.path import check_experiment, check_experiment_pushes
    from berthil.emulator.world import World
    from berthil.model import ArmModel
    from berthil.paths import resolve

    cfg = load_config_from_args(args)
    report, warnings = configured_bus_load(cfg.bus)
    model = ArmModel.from_mjcf(resolve(cfg.model.mjcf_path))
    path = check_experiment(cfg, model)
    # the emulated world's scripted pushes move the hand along X_d (eq. (8)): predicted too
    pushes = check_experiment_pushes(cfg, model, World(cfg.emulator.world).scripted_force_on_hand_n)
    layers = ["config/default.yaml", *args.config]
    print(
        f"config OK: {' + '.join(layers)}"
        + (f" + {len(args.overrides)} --set" if args.overrides else "")
    )
    print(
        f"bus load: {report.load_worst:.1%} worst case ({report.load_nominal:.1%} nominal)"
        f" at {cfg.bus.control_rate_hz:g} Hz"
    )
    closest = int(path.margin_rad.argmin())
    traj = cfg.controller.trajectory
    print(
        f"reference path ({traj.kind}): every joint >= {traj.path_margin_deg:g}° inside its"
        f" limits; closest {model.joint_names[closest]}"
        f" {math.degrees(path.margin_rad[closest]):.1f}° at t = {path.worst_time_s[closest]:.2f} s"
    )
    if pushes is not None:
        warnings = [*warnings, f"the scripted pushes (predicted): {pushes}"]
    for warning in warnings:
        print(f"warning: {warning}")
    return 0
