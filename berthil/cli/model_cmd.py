"""``berthil model info``: the arm model as both engines see it."""

from __future__ import annotations

import argparse
import sys

from berthil.cli.common import add_config_options, load_config_from_args


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("model", help="inspect the arm model (models/bert2_arm.xml)")
    msub = p.add_subparsers(dest="model_command", metavar="COMMAND", required=True)
    info = msub.add_parser(
        "info", help="joints, limits, masses, gravity torque at the neutral pose"
    )
    add_config_options(info)
    info.set_defaults(func=run_info)


def run_info(args: argparse.Namespace) -> int:
    import numpy as np
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from berthil.drives import DriveSet
    from berthil.model import ArmModel
    from berthil.paths import resolve

    cfg = load_config_from_args(args)
    model_path = resolve(cfg.model.mjcf_path)
    params_path = resolve(cfg.drives.params_path)
    arm = ArmModel.from_mjcf(model_path)
    drives = DriveSet.load(params_path)
    drives.check_joint_names(arm.joint_names, str(params_path))

    q0 = arm.neutral_pose_rad
    g0 = arm.gravity(q0)
    x0 = arm.position_ee_in_base(q0)
    console = Console() if sys.stdout.isatty() else Console(width=200)
    console.print(f"[bold]model[/bold] {model_path}")
    table = Table(title="joints")
    for col in (
        "joint",
        "node",
        "lower [deg]",
        "upper [deg]",
        "neutral [deg]",
        "gravity @ neutral [N·m]",
        "limit torque [N·m]",
        "gravity / limit",
    ):
        table.add_column(escape(col), justify="right" if col != "joint" else "left")
    for i, name in enumerate(arm.joint_names):
        tmax = drives.joints[i].max_torque_n_m
        table.add_row(
            name,
            str(drives.node_ids[i]),
            f"{np.degrees(arm.lower_limits_rad[i]):.2f}",
            f"{np.degrees(arm.upper_limits_rad[i]):.2f}",
            f"{np.degrees(q0[i]):.2f}",
            f"{g0[i]:+.4f}",
            f"{tmax:.2f}",
            f"{abs(g0[i]) / tmax:.1%}",
        )
    console.print(table)
    masses = Table(title="bodies")
    masses.add_column("body")
    masses.add_column(escape("mass [kg]"), justify="right")
    for body, m in arm.link_masses_kg.items():
        masses.add_row(body, f"{m:.3f}")
    masses.add_row("[bold]total[/bold]", f"{sum(arm.link_masses_kg.values()):.3f}")
    console.print(masses)
    console.print(
        escape("end effector at neutral pose, in base frame [m]: ")
        + f"x={x0[0]:+.4f} y={x0[1]:+.4f} z={x0[2]:+.4f}"
    )
    return 0
