"""``berthil report SESSION.mcap``: plots of Figs. 4-7 and metrics JSON from a session log."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "report",
        help="PNG plots (X/X_r/X_d, forces, c and currents) and metrics JSON from a session log",
    )
    p.add_argument("file", type=Path, metavar="SESSION.mcap")
    p.add_argument(
        "-o",
        "--output",
        type=Path,
        default=None,
        metavar="DIR",
        help="folder for the PNGs and metrics.json (default: SESSION_report/ next to the file)",
    )
    p.add_argument("--robot", default=None, help="only this robot's keys (default: any)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from berthil.log.recover import LogError
    from berthil.log.report import report

    if not args.file.is_file():
        raise LogError(f"{args.file}: no such file")
    out = args.output or args.file.with_name(args.file.stem + "_report")
    pngs, metrics_path = report(args.file, out, args.robot)
    m = json.loads(metrics_path.read_text())
    rms = m["tracking_rms_m"]
    inner = m["demand_tracking_rms_m"]
    after = m["tracking_rms_norm_after_skip_m"]
    if after is not None:
        print(f"tracking RMS |X - X_r| after the first {m['tracking_skip_s']:g} s:"
              f" {after * 1e3:.2f} mm")  # fmt: skip
    print(
        f"tracking RMS (X - X_r): x {rms['x'] * 1e3:.3f} mm, y {rms['y'] * 1e3:.3f} mm,"
        f" z {rms['z'] * 1e3:.3f} mm; (X - X_d): x {inner['x'] * 1e3:.3f} mm,"
        f" y {inner['y'] * 1e3:.3f} mm, z {inner['z'] * 1e3:.3f} mm;"
        f" saturated {m['saturation']['fraction']:.1%} of cycles;"
        f" c mean {m['c']['mean']:.3f}; late cycles {m['late_cycles']['count']}"
    )
    truth = {(p["axis"], p["start_s"]): p for p in m.get("pushes_truth_force", [])}
    for push in m["pushes"]:
        cfg = push.get("configured", {})
        ref = f" (configured {cfg['stiffness_n_per_m']:g})" if cfg else ""
        true = truth.get((push["axis"], push["start_s"]))
        scored = (
            f"; truth: {true['settled_force_n']:+.2f} N, K {true['stiffness_n_per_m']:.2f} N/m,"
            f" static K {_static(true)}"
            if true
            else ""
        )
        print(
            f"push {push['axis']} at {push['start_s']:.2f} s, {push['settled_force_n']:+.2f} N"
            f" on the hand: K {push['stiffness_n_per_m']:.2f} N/m{ref}, C"
            f" {push['damping_n_s_per_m']:.2f} N·s/m, M {push['mass_kg']:.2f} kg"
            f" (R² {push['r_squared']:.3f}), static K {_static(push)}{scored}"
        )
    windup = m.get("anti_windup")
    if windup is not None:
        outside = windup["c_one_fraction_outside"]
        for cl in windup["clamps"]:
            err, rec, end = cl["error_after_release_m"], cl["recovery_s"], cl["end_s"]
            when = (
                f"{cl['start_s']:.2f}-{end:.2f} s"
                if end is not None
                else (f"from {cl['start_s']:.2f} s (not released)")
            )
            c_part = (
                f" c = 1 in {outside:.1%} of the cycles outside clamps;"
                if outside is not None
                else ""
            )
            f_part = f"{cl['f_hat_norm_at_start_n']:.1f} -> peak {_num(cl['f_hat_norm_peak_n'])}"
            k_part = f"{cl['k_hat_norm_at_start']:.2f} -> peak {_num(cl['k_hat_norm_peak'], '.2f')}"
            err_mm = _num(None if err is None else err * 1e3, ".2f")
            recovered = f" {rec:.2f} s after the release" if rec is not None else ": never"
            print(
                f"{cl['label']} {when}:{c_part} max |current|"
                f" {_num(cl['max_abs_current_ma'], '.0f')} mA (limit"
                f" {_num(cl['current_limit_ma'], '.0f')}); ||f_hat|| {f_part} N, ||K_hat||"
                f" {k_part}; |X - X_r| from {windup['recovery_check_s']:g} s after the release:"
                f" max {err_mm} mm; under {windup['recovered_error_m'] * 1e3:g} mm for good"
                f"{recovered}"
            )
    for p in [*pngs, metrics_path]:
        print(f"wrote {p}")
    return 0


def _static(fit: dict[str, object]) -> str:
    k = fit["static_stiffness_n_per_m"]
    return f"{k:.2f} N/m" if isinstance(k, float) else "n/a (not settled)"


def _num(value: float | None, fmt: str = ".1f") -> str:
    return "n/a" if value is None else format(value, fmt)
