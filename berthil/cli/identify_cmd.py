"""``berthil identify``: φ of eq. (19), T_G = φ·W(q), on an excitation trajectory.

Needs a valid bridge calibration (``berthil calibrate``; refused otherwise, naming it).
Runs :func:`~berthil.calibration.identify.identify_gravity` on a session
(:mod:`berthil.cli.arm_session`: the in-process emulator in lock-step by default),
writes ``gravity_parameters.yaml`` and ``gravity_identification.png`` to
``calibration.results_dir`` and prints a summary table and the paths.
"""

from __future__ import annotations

import argparse

from berthil.cli.arm_session import add_session_options


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "identify",
        help="gravity torque parameters φ of eq. (19) by RLS on an excitation trajectory",
    )
    add_session_options(p, operator=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from datetime import datetime, timezone

    import numpy as np
    from rich.markup import escape

    from berthil.calibration.errors import CalibrationFileError
    from berthil.calibration.identify import identify_gravity
    from berthil.calibration.plots import plot_identification
    from berthil.calibration.results import (
        CALIBRATE_COMMAND,
        ResultPaths,
        check_emulated_source,
        load_bridge_calibration,
        write_gravity_parameters,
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
    bridge = load_bridge_calibration(
        paths.bridge_calibration, robot=model.robot_name, joint_names=model.joint_names
    )
    arm_session = open_arm_session(args, cfg)
    out.print(
        f"berthil identify: {escape(arm_session.description)}; bridge calibration"
        f" {bridge.calibration_id} ({bridge.created_utc})"
    )
    if arm_session.emulator_plant_id is not None:
        # the torques of one emulated arm measured with the bridges of another are wrong
        try:
            check_emulated_source(
                bridge.source,
                arm_session.emulator_plant_id,
                paths.bridge_calibration,
                CALIBRATE_COMMAND,
            )
        except CalibrationFileError:
            arm_session.session.close()
            raise
    done = run_held(
        arm_session,
        model,
        cfg,
        out,
        lambda arm, bar: identify_gravity(arm, bridge, cfg.calibration, progress=bar),
    )
    if done is None:
        return INTERRUPTED
    ident, wall_s = done
    val = ident.validation
    batch = ident.batch
    record = ident.record(
        calibration=bridge,
        created_utc=datetime.now(timezone.utc),
        emulator_seed=arm_session.emulator_seed,
        emulator_plant_id=arm_session.emulator_plant_id,
    )
    summary = record.fit
    write_gravity_parameters(paths.gravity_parameters, record)
    plot_identification(
        ident,
        model.joint_names,
        paths.gravity_plot,
        title=f"φ identification {record.identification_id} (calibration {bridge.calibration_id})",
    )

    table = summary_table(
        f"φ identification {record.identification_id}",
        (
            "joint",
            "fit residual RMS [N·m]",
            "held-out RMS [N·m]",
            "held-out RMS [% of max |G|]",
            "max |G| [N·m]",
        ),
    )
    for i, name in enumerate(model.joint_names):
        table.add_row(
            name,
            f"{batch.residual_rms_n_m[i]:.4f}",
            f"{val.rms_n_m[i]:.4f}",
            f"{100.0 * val.relative_rms[i]:.3f} %",
            f"{val.largest_gravity_torque_n_m[i]:.3f}",
        )
    out.print(table)
    cond = ident.conditioning
    tail = ident.rls_parameter_change[-max(1, len(ident.rls_parameter_change) // 10) :]
    out.print(
        f"W: {ident.regressor.name} ({ident.regressor.n_terms} terms:"
        f" {', '.join(ident.regressor.term_names)}); {summary.n_samples} samples on"
        f" {ident.waypoints_rad.shape[0]} waypoints, {summary.n_validation_poses} held-out"
        " poses"
    )
    out.print(
        f"stacked regressor: rank {cond.rank}/{ident.regressor.n_terms}, condition number"
        f" {cond.condition_number:.2f}; RLS (λ = {summary.forgetting_factor:g}): ‖Δφ‖ over the"
        f" last 10 % of updates <= {float(np.max(tail)):.2e}, max |φ_RLS − φ_batch| ="
        f" {ident.rls_batch_difference:.2e} N·m"
    )
    out.print(f"{ident.duration_s:.1f} s of arm time in {wall_s:.1f} s wall")
    for line in stats_lines(ident.stats, model.joint_names, arm_session.session.period_s):
        out.print(escape(line))
    out.print(f"wrote {escape(str(paths.gravity_parameters))}")
    out.print(f"wrote {escape(str(paths.gravity_plot))}")
    return 0
