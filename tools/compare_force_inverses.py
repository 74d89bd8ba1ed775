"""Study: F_ext from known pushes with the SVD, plain and damped inverses of J, and the
dead zone and SVD threshold that the defaults are tuned from.

Against the lock-step emulator (noise on, seeded): ``calibrate_bridges`` and
``identify_gravity`` with the config given (default: the defaults), then known pushes
(``berthil.calibration.force_check``) at seeded poses — the acceptance's 20 (12
anywhere with |elbow| >= 20°, 8 near elbow-straight with 10° <= |elbow| <= 20°) and 6
more at elbow-straight (|elbow| <= 3°, where the hand cannot feel a force along the
arm). Every estimator variant is evaluated on the same recorded windows. Prints the
Markdown tables of the README:

1. per inverse and pose group: cases within 10 % or 0.3 N of the truth, median and
   largest error, and the mean |F_ext| reported with nothing touching the hand;
2. the SVD inverse over a grid of dead zones and thresholds on the acceptance's 20.

    python tools/compare_force_inverses.py
    python tools/compare_force_inverses.py -c config/experiments/model_error.yaml
"""

from __future__ import annotations

import argparse
from datetime import datetime, timezone

import numpy as np

from berthil.calibration import ForceInverse
from berthil.calibration.calibrate import calibrate_bridges
from berthil.calibration.force_check import (
    DEFAULT_PUSH_GROUPS,
    PushEvaluation,
    PushGroup,
    emulator_push_hooks,
    evaluate_pushes,
    push_cases,
    record_pushes,
)
from berthil.calibration.identify import IdentificationSettings, identify_gravity
from berthil.calibration.procedure import HeldArm, WorldOperator
from berthil.calibration.results import make_estimator
from berthil.config import load_config
from berthil.model import ArmModel
from berthil.session import LockstepSession

AT_SINGULARITY = PushGroup("at elbow-straight", 6, 0.0, 3.0)
FORCE_RANGE_N = (2.0, 10.0)
DEAD_ZONES_N_M = (0.0, 0.005, 0.01, 0.02, 0.04)  # shoulder joints; distal joints half
THRESHOLDS_M_PER_RAD = (0.005, 0.01, 0.02, 0.03)


def _row(label: str, ev: PushEvaluation, sel: np.ndarray) -> str:
    err = ev.error_n[sel]
    ok = ev.within(0.1, 0.3)[sel]
    return (
        f"| {label} | {int(ok.sum())}/{int(sel.sum())} | {np.median(err):.3f} |"
        f" {err.max():.3f} | {ev.free_force_n[sel].mean():.3f} |"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-c", "--config", action="append", default=[], metavar="FILE")
    parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE")
    parser.add_argument("--seed", type=int, default=4, help="draws the push cases")
    args = parser.parse_args()
    cfg = load_config(args.config, args.set)
    cal = cfg.calibration
    model = ArmModel.from_mjcf()
    with (
        LockstepSession.from_config(cfg) as session,
        HeldArm.start(session, model, cal) as arm,
    ):
        bridge_run = calibrate_bridges(arm, WorldOperator.of_world(session.world), cal)
        now = datetime.now(timezone.utc)
        bridge = bridge_run.record(
            robot=model.robot_name, created_utc=now, emulator_seed=cfg.emulator.seed
        )
        ident = identify_gravity(arm, bridge, cal)
        limits = IdentificationSettings.from_config(cal, session.drives)
        cases = push_cases(
            model,
            (*DEFAULT_PUSH_GROUPS, AT_SINGULARITY),
            force_range_n=FORCE_RANGE_N,
            margin_rad=limits.margin_rad,
            torque_limit_n_m=limits.torque_limit_n_m,
            seed=args.seed,
        )
        records = record_pushes(arm, cases, emulator_push_hooks(session))
    gravity = ident.record(calibration=bridge, created_utc=now, emulator_seed=cfg.emulator.seed)
    est = make_estimator(bridge, gravity, cal.external_force)
    ext = cal.external_force
    groups = np.array([r.case.group for r in records])
    acceptance = groups != AT_SINGULARITY.label
    print(
        f"Emulator seed {cfg.emulator.seed}, push seed {args.seed}; {len(records)} pushes of"
        f" {FORCE_RANGE_N[0]:g}-{FORCE_RANGE_N[1]:g} N along ±x, ±y or ±z; dead zone"
        f" {list(ext.dead_zone_n_m)} N·m, SVD threshold {ext.min_singular_value_m_per_rad:g}"
        f" m/rad, damping {ext.damping_m_per_rad:g} m/rad; held-out φ RMS"
        f" {', '.join(f'{100 * x:.2f}' for x in ident.validation.relative_rms)} % of max |G|."
    )
    print()
    print(
        "| inverse, poses | within 10 % or 0.3 N | median error [N] | largest error [N] |"
        " mean \\|F\\| untouched [N] |"
    )
    print("|---|---:|---:|---:|---:|")
    for method in ForceInverse:
        ev = evaluate_pushes(records, est.replace(method=method), model)
        print(_row(f"{method.value}, acceptance's 20", ev, acceptance))
        for g in (*DEFAULT_PUSH_GROUPS, AT_SINGULARITY):
            print(_row(f"{method.value}, {g.label}", ev, groups == g.label))
    smin = evaluate_pushes(records, est, model).min_singular_value_m_per_rad
    print()
    for g in (*DEFAULT_PUSH_GROUPS, AT_SINGULARITY):
        s = smin[groups == g.label]
        print(f"- {g.label}: σ_min(J) {s.min():.4f}-{s.max():.4f} m/rad")
    print()
    print(
        "SVD inverse on the acceptance's 20: cases within 10 % or 0.3 N / largest error [N]"
        " / mean |F| untouched [N]; dead zone per joint (shoulder, shoulder, distal,"
        " distal) = (d, d, d/2, d/2)."
    )
    print()
    heads = " | ".join(f"σ_min {t:g} m/rad" for t in THRESHOLDS_M_PER_RAD)
    print(f"| dead zone d [N·m] | {heads} |")
    print("|---:|" + "---:|" * len(THRESHOLDS_M_PER_RAD))
    sub = [r for r, a in zip(records, acceptance, strict=True) if a]
    for d in DEAD_ZONES_N_M:
        cells = []
        for t in THRESHOLDS_M_PER_RAD:
            ev = evaluate_pushes(
                sub,
                est.replace(
                    method=ForceInverse.SVD,
                    dead_zone_n_m=(d, d, d / 2, d / 2),
                    min_singular_value_m_per_rad=t,
                ),
                model,
            )
            ok = ev.within(0.1, 0.3)
            cells.append(
                f"{int(ok.sum())}/{len(ok)} / {ev.error_n.max():.2f} / {ev.free_force_n.mean():.2f}"
            )
        print(f"| {d:g} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
