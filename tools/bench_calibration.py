"""Benchmark: the per-cycle calibration math the controller runs, scalar Python against numpy.

Per control cycle the controller turns bridge counts into torque, evaluates the
gravity torque φ·W(q) of eq. (19), subtracts and dead-zones it, and maps the external
torque to a force through the SVD inverse of J. This times each step and the whole
``ExternalForceEstimator.estimate`` call (J given: the controller has it from
``ArmModel.evaluate``), against the same arithmetic written with numpy
(``numpy.linalg.svd``, ``pinv``, matrix products). Each variant cycles through 64
seeded poses; all variants run in one process, interleaved repeat by repeat.

    python tools/bench_calibration.py            # print the Markdown table
    python tools/bench_calibration.py --write    # also update BENCHMARKS.md
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from benchlib import bench_main, machine_line

from berthil.calibration import (
    AXIAL,
    GENERAL,
    MONOMIAL,
    ExternalForceEstimator,
    ForceInverse,
    force_from_torque,
)
from berthil.calibration.derivation import random_poses
from berthil.calibration.external import force_from_torque_reference
from berthil.model import ArmModel

N_POSES = 64
SIGMA_MIN = 0.01
DEAD_ZONE = (0.02, 0.02, 0.01, 0.01)
SCALE = (671.3, 640.2, 1345.8, 1279.4)
OFFSET = (-212.4, 87.9, 260.1, -35.6)


@dataclass(frozen=True)
class Variant:
    group: str
    name: str
    call: Callable[[int], object]  # argument: pose index
    baseline: bool = False


def _variants() -> list[Variant]:
    arm = ArmModel.from_mjcf()
    q = random_poses(arm, N_POSES, 0)
    q_lists = q.tolist()
    g = np.stack([arm.gravity(x) for x in q])
    phi_t, *_ = np.linalg.lstsq(AXIAL.evaluate_many(q), g, rcond=None)
    phi = np.ascontiguousarray(phi_t.T)
    jac = [arm.jacobian_position(x) for x in q]
    jac_lists = [j.tolist() for j in jac]
    push = np.array([2.0, -3.0, 4.0])
    tau = [g[k] - jac[k].T @ push for k in range(N_POSES)]
    counts = [np.rint(np.array(OFFSET) + np.array(SCALE) * t).astype(np.int64) for t in tau]
    t_ext = [(-jac[k].T @ push).tolist() for k in range(N_POSES)]
    est = ExternalForceEstimator(
        scale_counts_per_n_m=SCALE,
        offset_counts=OFFSET,
        phi=phi,
        regressor=AXIAL,
        dead_zone_n_m=DEAD_ZONE,
        min_singular_value_m_per_rad=SIGMA_MIN,
    )
    scale_a, offset_a, dz_a = np.array(SCALE), np.array(OFFSET), np.array(DEAD_ZONE)

    def numpy_estimate(k: int) -> object:
        t_meas = (counts[k] - offset_a) / scale_a
        t_g = phi @ AXIAL.evaluate(q[k])
        d = t_meas - t_g
        t = np.sign(d) * np.maximum(np.abs(d) - dz_a, 0.0)
        u, s, vt = np.linalg.svd(jac[k], full_matrices=False)
        keep = s >= SIGMA_MIN
        inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
        return u @ (inv * (vt @ t))

    svd, pinv, damped = ForceInverse.SVD, ForceInverse.PINV, ForceInverse.DAMPED
    return [
        Variant("W(q)", "axial, numpy evaluate_many (1 row)",
                lambda k: AXIAL.evaluate_many(q[k : k + 1]), True),
        Variant("W(q)", "axial (7 terms), scalar evaluate_list",
                lambda k: AXIAL.evaluate_list(q_lists[k])),
        Variant("W(q)", "axial, evaluate (ndarray out)", lambda k: AXIAL.evaluate(q[k])),
        Variant("W(q)", "monomial (13 terms), scalar",
                lambda k: MONOMIAL.evaluate_list(q_lists[k])),
        Variant("W(q)", "general (37 terms), scalar",
                lambda k: GENERAL.evaluate_list(q_lists[k])),
        Variant("T_G", "numpy matmul: phi @ W.evaluate(q)",
                lambda k: phi @ AXIAL.evaluate(q[k]), True),
        Variant("T_G", "scalar: gravity_torque_list",
                lambda k: est.gravity_torque_list(q_lists[k])),
        Variant("T_G", "pinocchio model G(q) (reference)", lambda k: arm.gravity(q[k])),
        Variant("F_ext", "numpy.linalg.svd inverse",
                lambda k: force_from_torque_reference(jac[k], t_ext[k], svd, SIGMA_MIN), True),
        Variant("F_ext", "numpy.linalg.pinv",
                lambda k: force_from_torque_reference(jac[k], t_ext[k], pinv)),
        Variant("F_ext", "closed form, svd (J.tolist() incl.)",
                lambda k: force_from_torque(jac[k].tolist(), t_ext[k], svd, SIGMA_MIN)),
        Variant("F_ext", "closed form, svd (J as lists)",
                lambda k: force_from_torque(jac_lists[k], t_ext[k], svd, SIGMA_MIN)),
        Variant("F_ext", "closed form, damped",
                lambda k: force_from_torque(jac_lists[k], t_ext[k], damped, 0.0, 0.02)),
        Variant("cycle", "numpy: counts -> F_ext", numpy_estimate, True),
        Variant("cycle", "ExternalForceEstimator.estimate",
                lambda k: est.estimate(q[k], counts[k], jac[k])),
    ]  # fmt: skip


def _time(call: Callable[[int], object], iterations: int) -> float:
    """Time per call over ``iterations`` calls [us]."""
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter_ns()
        for i in range(iterations):
            call(i % N_POSES)
        elapsed = time.perf_counter_ns() - start
    finally:
        if gc_was_enabled:
            gc.enable()
    return elapsed / iterations / 1000.0


def run(iterations: int, repeats: int) -> str:
    """Run every variant ``repeats`` times, interleaved, and return the Markdown report."""
    variants = _variants()
    for v in variants:
        _time(v.call, max(1, iterations // 10))
    samples: dict[str, list[float]] = {v.name: [] for v in variants}
    for _ in range(repeats):
        for v in variants:
            samples[v.name].append(_time(v.call, iterations))
    med = {name: statistics.median(x) for name, x in samples.items()}
    base = {v.group: med[v.name] for v in variants if v.baseline}
    lines = [
        f"Per call, {repeats} repeats x {iterations} calls over {N_POSES} seeded poses, "
        "interleaved; median and min-max over the repeats; speed-up = the group's numpy "
        "baseline median / variant median. *cycle* = counts → T_meas, φ·W(q), dead zone, "
        "SVD inverse (J given), what the controller calls once per cycle.",
        "",
        "| step | variant | median [us] | min-max [us] | speed-up |",
        "|---|---|---:|---:|---:|",
    ]
    for v in variants:
        x = samples[v.name]
        lines.append(
            f"| {v.group} | {v.name} | {med[v.name]:.2f} | {min(x):.2f}-{max(x):.2f} "
            f"| {base[v.group] / med[v.name]:.1f}x |"
        )
    lines += ["", machine_line("numpy", "pin")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_calibration",
        title="Calibration math per control cycle (tools/bench_calibration.py)",
        doc=__doc__,
        run=run,
        default_iterations=5000,
        argv=argv,
    )


if __name__ == "__main__":
    raise SystemExit(main())
