"""``berthil calibrate``: the strain-gauge bridges' scale and offset by hanging weights.

Runs :func:`~berthil.calibration.calibrate.calibrate_bridges` on a session
(:mod:`berthil.cli.arm_session`: the in-process emulator in lock-step by default),
writes ``bridge_calibration.yaml`` and ``bridge_calibration.png`` to
``calibration.results_dir`` and prints a summary table and the paths.
"""

from __future__ import annotations

import argparse

from berthil.cli.arm_session import add_session_options


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "calibrate",
        help="bridge scale and offset per joint by hanging weights at held poses",
    )
    add_session_options(p, operator=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from datetime import datetime, timezone

    from rich.markup import escape

    from berthil.calibration.calibrate import calibrate_bridges
    from berthil.calibration.errors import CalibrationFileError
    from berthil.calibration.plots import plot_bridge_fit
    from berthil.calibration.results import (
        ResultPaths,
        load_gravity_parameters,
        write_bridge_calibration,
    )
    from berthil.cli.arm_session import (
        INTERRUPTED,
        console,
        load_model,
        open_arm_session,
        run_held,
        stats_lines,
        summary_table,
    )
    from berthil.cli.common import load_config_from_args

    cfg = load_config_from_args(args)
    out = console()
    model = load_model(cfg)
    paths = ResultPaths.from_config(cfg.calibration)
    arm_session = open_arm_session(args, cfg)
    out.print(f"berthil calibrate: {escape(arm_session.description)}")
    operator = arm_session.operator(args, cfg)
    done = run_held(
        arm_session,
        model,
        cfg,
        out,
        lambda arm, bar: calibrate_bridges(arm, operator, cfg.calibration, progress=bar),
    )
    if done is None:
        return INTERRUPTED
    run_, wall_s = done
    record = run_.record(
        robot=model.robot_name,
        created_utc=datetime.now(timezone.utc),
        emulator_seed=arm_session.emulator_seed,
        emulator_plant_id=arm_session.emulator_plant_id,
    )
    write_bridge_calibration(paths.bridge_calibration, record)
    plot_bridge_fit(
        run_.fit,
        model.joint_names,
        paths.bridge_plot,
        title=f"bridge calibration {record.calibration_id}"
        + (f" (emulator seed {arm_session.emulator_seed})" if arm_session.simulated else ""),
    )

    table = summary_table(
        f"bridge calibration {record.calibration_id}",
        (
            "joint",
            "scale [counts/(N·m)]",
            "offset [counts]",
            "residual RMS [counts]",
            "max |Δτ| [N·m]",
        ),
    )
    for name, j in run_.fit.joints.items():
        table.add_row(
            name,
            f"{j.scale_counts_per_n_m:.3f} ± {j.scale_standard_error_counts_per_n_m:.3f}",
            f"{j.offset_counts:.2f} ± {j.offset_standard_error_counts:.2f}",
            f"{j.scale_residual_rms_counts:.2f} / {j.offset_residual_rms_counts:.2f}",
            f"{j.torque_change_max_n_m:.3f}",
        )
    out.print(table)
    out.print(
        f"{run_.fit.n_poses} poses x {1 + len(run_.weights_kg)} readings (weights"
        f" {', '.join(f'{w:g}' for w in run_.weights_kg)} kg); residual RMS: scale fit /"
        f" offset fit; {run_.duration_s:.1f} s of arm time in {wall_s:.1f} s wall"
    )
    for line in stats_lines(run_.stats, model.joint_names, arm_session.session.period_s):
        out.print(escape(line))
    for w in run_.fit.warnings:
        out.print(f"[yellow]warning:[/yellow] {escape(w.message)}")
    if paths.gravity_parameters.is_file():
        try:
            load_gravity_parameters(paths.gravity_parameters, calibration=record)
        except CalibrationFileError:
            out.print(
                f"note: {escape(str(paths.gravity_parameters))} belongs to another calibration:"
                " run `berthil identify`"
            )
    out.print(f"wrote {escape(str(paths.bridge_calibration))}")
    out.print(f"wrote {escape(str(paths.bridge_plot))}")
    return 0
