"""Benchmark: one control step (all the math of one cycle) against a plain numpy version.

The states are those of the default experiment's Fig. 4 circle at 500 Hz (the posture
the path check predicts along it, with encoder-sized noise), replayed into fresh
controllers, so every variant computes exactly the same cycles. Each call is timed on its own
(``perf_counter_ns``); repeats are interleaved variant by variant so that the noise of a
shared machine hits them alike.

Variants:

* ``fast step``: ``ComplianceController.step`` (model terms, eqs. (3)-(18), currents);
* ``fast step + X_r sample``: the same plus the trajectory's ``sample`` of the cycle;
* ``numpy reference step``: the same equations written plainly in numpy with one
  ``ArmModel`` call per term and ``numpy.linalg`` (``tests/control_reference.py``);
* ``CycleTerms.update``: the fast step's model evaluation alone;
* ``ArmModel.evaluate``, ``3 ArmModel calls`` (X, J, M): the model API, for reference;
* ``plant alone``: ``ArmSimulation.step_period`` at a 1 kHz period, world idle
  (``tools/bench_plant.py``'s first scenario), the yardstick the target is set against.

    python tools/bench_control.py               # print the Markdown section
    python tools/bench_control.py --write       # also update BENCHMARKS.md
"""

from __future__ import annotations

import gc
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from benchlib import bench_main, machine_line

from berthil.config import load_config
from berthil.control.law import ComplianceController
from berthil.control.path import check_path
from berthil.control.posture import PostureParams
from berthil.control.trajectory import trajectory_from_config
from berthil.emulator import ArmSimulation
from berthil.model import ArmModel, CycleTerms
from berthil.paths import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "tests"))
from control_reference import ReferenceController

FloatArray = npt.NDArray[np.float64]
Cycle = tuple[FloatArray, FloatArray, list[float], list[float], list[float], list[float], float]


def record_cycles(n: int) -> list[Cycle]:
    """``n`` cycles on the default experiment's Fig. 4 circle (500 Hz), from t = 4 s.

    Joint angles from the path check's prediction of the posture along the path, q̇ from
    their differences, both with seeded noise of the size the encoders and the tracking
    error give (so e, r and the adaptation are not zero).
    """
    cfg = load_config()
    period = 1.0 / cfg.bus.control_rate_hz
    model = ArmModel.from_mjcf()
    q_start = np.deg2rad(np.array(cfg.emulator.initial_position_deg))
    traj = trajectory_from_config(
        cfg.controller.trajectory, model.position_ee_in_base(q_start).tolist()
    )
    posture = PostureParams.from_config(
        cfg.controller.posture, model.lower_limits_rad, model.upper_limits_rad
    )
    report = check_path(model, traj, q_start, posture, 0.0, period)
    first = round(4.0 / period)
    if first + n + 1 > len(report.times_s):
        raise SystemExit(f"--iterations at most {len(report.times_s) - first - 1} here")
    rng = np.random.default_rng(7)
    zero = [0.0, 0.0, 0.0]
    cycles: list[Cycle] = []
    for k in range(first, first + n):
        t = float(report.times_s[k])
        q = report.q_rad[k] + rng.normal(0.0, 2e-4, 4)
        v = (report.q_rad[k + 1] - report.q_rad[k]) / period + rng.normal(0.0, 2e-3, 4)
        cycles.append((q, v, *traj.sample(t), zero, t))
    return cycles


def _timed(call: Callable[[int], object], n: int) -> list[float]:
    """Per-call durations [µs] of call(0) ... call(n - 1), GC off."""
    out = [0.0] * n
    clock = time.perf_counter_ns
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for i in range(n):
            start = clock()
            call(i)
            out[i] = (clock() - start) * 1e-3
    finally:
        if gc_was_enabled:
            gc.enable()
    return out


def make_variants(cycles: list[Cycle]) -> dict[str, Callable[[], Callable[[int], object]]]:
    """Each variant: a factory that builds fresh state and returns the per-cycle call."""
    cfg = load_config()
    period = 1.0 / cfg.bus.control_rate_hz
    model = ArmModel.from_mjcf()
    em = ArmSimulation.from_config(cfg, 0.001)
    drives = em.drives
    q_start = cycles[0][0]
    traj = trajectory_from_config(
        cfg.controller.trajectory, model.position_ee_in_base(q_start).tolist()
    )

    def fast() -> Callable[[int], object]:
        ctl = ComplianceController(model, drives, cfg.controller, period)
        ctl.reset(q_start)
        step = ctl.step

        def call(i: int) -> object:
            q, v, x_r, xd_r, xdd_r, f, _ = cycles[i]
            return step(q, v, x_r, xd_r, xdd_r, f)

        return call

    def fast_with_sample() -> Callable[[int], object]:
        ctl = ComplianceController(model, drives, cfg.controller, period)
        ctl.reset(q_start)
        step = ctl.step
        sample = traj.sample

        def call(i: int) -> object:
            q, v, _, _, _, f, t = cycles[i]
            x_r, xd_r, xdd_r = sample(t)
            return step(q, v, x_r, xd_r, xdd_r, f)

        return call

    def reference() -> Callable[[int], object]:
        ctl = ReferenceController(model, drives, cfg.controller, period)
        ctl.reset(q_start)
        arrays = [
            (q, v, np.array(x_r), np.array(xd_r), np.array(xdd_r), np.array(f))
            for q, v, x_r, xd_r, xdd_r, f, _ in cycles
        ]

        def call(i: int) -> object:
            return ctl.step(*arrays[i])

        return call

    def terms() -> Callable[[int], object]:
        t = CycleTerms(model)
        return lambda i: t.update(cycles[i][0])

    def evaluate() -> Callable[[int], object]:
        return lambda i: model.evaluate(cycles[i][0], cycles[i][1])

    def three_calls() -> Callable[[int], object]:
        def call(i: int) -> object:
            q = cycles[i][0]
            return model.position_ee_in_base(q), model.jacobian_position(q), model.mass_matrix(q)

        return call

    def plant() -> Callable[[int], object]:
        em.reset()
        hold_ma = np.array(em.plant.mj_data.qfrc_bias) / drives.torque_per_current_n_m_per_ma
        wiggle = 300.0 * np.sin(2.0 * np.pi * np.arange(len(cycles))[:, None] / 1000.0 * 0.5)
        commands = list(hold_ma + wiggle)
        return lambda i: em.step_period(commands[i])

    return {
        "fast step": fast,
        "fast step + X_r sample": fast_with_sample,
        "numpy reference step": reference,
        "CycleTerms.update (model terms alone)": terms,
        "ArmModel.evaluate()": evaluate,
        "3 ArmModel calls (X, J, M)": three_calls,
        "plant alone (ArmSimulation.step_period, 1 kHz)": plant,
    }


def run(iterations: int, repeats: int) -> str:
    """Time every variant ``repeats`` times, interleaved; return the Markdown section body."""
    cycles = record_cycles(iterations)
    variants = make_variants(cycles)
    for factory in variants.values():  # warm up
        _timed(factory(), min(iterations, 200))
    samples: dict[str, list[float]] = {name: [] for name in variants}
    medians: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, factory in variants.items():
            durations = _timed(factory(), iterations)
            samples[name].extend(durations)
            medians[name].append(statistics.median(durations))
    stats = {}
    for name, values in samples.items():
        values.sort()
        p99 = values[min(len(values) - 1, int(0.99 * len(values)))]
        stats[name] = (statistics.median(values), p99, min(medians[name]), max(medians[name]))
    fast_median = stats["fast step"][0]
    ref_median = stats["numpy reference step"][0]
    plant_median = stats["plant alone (ArmSimulation.step_period, 1 kHz)"][0]
    lines = [
        "One control step = all the math of one cycle: model terms (X, J, G, ∂G/∂q, M), "
        "reference model (8), adaptive law (3)-(7)/(12)-(16), anti-windup (10), (11), (17), "
        "posture torque and null-space projection (9), Sat and torque → current (18). "
        f"{iterations} cycles of the default experiment (Fig. 4 circle, 500 Hz, predicted "
        f"posture with encoder-sized noise) replayed per repeat, {repeats} repeats interleaved, "
        "each call timed alone; median "
        "and p99 over all calls, spread = min-max of the per-repeat medians. On a shared "
        "machine the p99 includes preemption by other processes (a few ms), which hits the "
        "longer calls more often.",
        "",
        "| variant | median [us] | p99 [us] | spread of medians [us] | vs fast step |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, (median, p99, lo, hi) in stats.items():
        lines.append(
            f"| {name} | {median:.1f} | {p99:.1f} | {lo:.1f}-{hi:.1f} "
            f"| {median / fast_median:.2f}x |"
        )
    lines += [
        "",
        f"Speed-up of the fast step over the numpy reference: **{ref_median / fast_median:.1f}x** "
        f"(target >= 6x). Plant alone: {1e6 / plant_median:,.0f} cycles/s "
        f"({plant_median:.1f} us per cycle) in the same run; fast step median "
        f"{fast_median:.1f} us, i.e. **{fast_median * (1e6 / plant_median) / 25_000.0:.1f}"
        " us scaled to a machine where the plant runs 25,000 cycles/s** (target <= 40 us).",
        "",
        machine_line("numpy", "pin", "mujoco"),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_control",
        title="Control step (tools/bench_control.py)",
        doc=__doc__,
        run=run,
        default_iterations=2000,
        argv=argv,
    )


if __name__ == "__main__":
    raise SystemExit(main())
