"""Study: how small W(q) of eq. (19) can be for this arm, and what a smaller one costs.

Prints a Markdown report (the README's table comes from it): for each basis of
:mod:`berthil.calibration.regressor` the number of terms, whether the model's gravity
torque lies in its span (worst error at random poses), the condition number of the
stacked regressor over the joint limits; the two derivation routes of
:mod:`berthil.calibration.derivation`; and the best W of the paper's size (6 terms)
drawn from the model's distinct sin/cos products, with its RMS error per joint relative
to that joint's largest gravity torque.

    python tools/study_gravity_regressor.py
"""

from __future__ import annotations

import numpy as np

from berthil.calibration import AXIAL, GENERAL, MONOMIAL, regressor_conditioning
from berthil.calibration.derivation import (
    base_gravity_regressor,
    best_subset,
    fit_error,
    gravity_products,
    random_poses,
)
from berthil.model import ArmModel


def main() -> int:
    arm = ArmModel.from_mjcf()
    q_far = random_poses(arm, 400, 11, within_limits=False)
    q_lim = random_poses(arm, 2000, 12)
    g = np.stack([arm.gravity(x) for x in q_far])
    print("| W | terms | worst error vs model G [N·m] | condition in the limits |")
    print("|---|---:|---:|---:|")
    for reg in (AXIAL, MONOMIAL, GENERAL):
        w = reg.evaluate_many(q_far)
        phi_t, *_ = np.linalg.lstsq(w, g, rcond=None)
        err = float(np.max(np.abs(w @ phi_t - g)))
        cond = regressor_conditioning(reg.evaluate_many(q_lim)).condition_number
        print(f"| {reg.name} | {reg.n_terms} | {err:.1e} | {cond:.1f} |")
    products = gravity_products(arm)
    model_base = base_gravity_regressor(arm, "model")
    all_base = base_gravity_regressor(arm, "all")
    print()
    print(f"- distinct sin/cos products of the model's G: {len(products)}")
    print(
        f"- pinocchio regressor, model's non-zero parameters: {model_base.n_parameters} "
        f"parameters, base rank {model_base.base_rank}, function span "
        f"{model_base.function_dimension}, {len(model_base.products)} products"
    )
    print(
        f"- pinocchio regressor, all 40 parameters: base rank {all_base.base_rank}, "
        f"function span {all_base.function_dimension}, {len(all_base.products)} products"
    )
    print()
    names = arm.joint_names
    print("| W of 6 terms | " + " | ".join(names) + " | worst |")
    print("|---|" + "---:|" * (len(names) + 1))
    for label, reg in (
        ("best 6 of the 12 products + constant", MONOMIAL),
        ("axial without constant", AXIAL),
    ):
        fit = best_subset(arm, reg, 6)
        cells = " | ".join(f"{100 * x:.2f} %" for x in fit.relative_rms)
        print(f"| {label}: {', '.join(fit.term_names)} | {cells} | {100 * fit.worst:.2f} % |")
    rel, gmax = fit_error(arm, AXIAL.evaluate_many(q_lim), q_lim)
    print()
    print("largest |G| per joint in the limits [N·m]: " + ", ".join(f"{x:.3f}" for x in gmax))
    print("axial, relative RMS per joint: " + ", ".join(f"{x:.1e}" for x in rel))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
