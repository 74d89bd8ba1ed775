"""Benchmark: lock-step emulated cycles per second (physics + sensors) at a 1 kHz period.

One cycle is one ``ArmSimulation.step_period(current_ma)``: the drives' current path,
the MuJoCo steps of one control period, the world's forces and the sensor readings
in protocol units; no bus, no controller (the commands are precomputed: gravity
compensation at the start pose plus slow sinusoids of a few hundred mA).

Scenarios, each timed on a fresh emulator reset before every repeat, interleaved
repeat by repeat so that the noise of a shared machine hits them alike:

* ``free arm``: default config, world idle (the common case);
* ``+ push and clamp``: a step force and a clamp active (the world's path);
* ``+ current-loop lag``: a 0.5 ms current loop (the per-step drive path);
* ``+ truth() each cycle``: the ground-truth snapshot the bus layer may publish;
* ``500 Hz period``: two physics steps per cycle, for reference.

    python tools/bench_plant.py               # print the Markdown section
    python tools/bench_plant.py --write       # also update BENCHMARKS.md
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from benchlib import bench_main, machine_line

from berthil.config import load_config
from berthil.emulator import ArmSimulation

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    name: str
    rate_hz: float
    overrides: tuple[str, ...] = ()
    world: Callable[[ArmSimulation], object] | None = None
    with_truth: bool = False


def _push_and_clamp(em: ArmSimulation) -> object:
    em.world.push([0.0, 5.0, -3.0])
    return em.world.clamp(3000.0, 100.0)


SCENARIOS = (
    Scenario("free arm (world idle)", 1000.0),
    Scenario("+ push and clamp active", 1000.0, world=_push_and_clamp),
    Scenario(
        "+ current-loop lag 0.5 ms", 1000.0, ("emulator.drive.current_loop_time_constant_s=0.0005",)
    ),
    Scenario("+ truth() each cycle", 1000.0, with_truth=True),
    Scenario("500 Hz period (2 physics steps)", 500.0),
)


class Bench:
    """One scenario's emulator and its precomputed commands."""

    def __init__(self, scenario: Scenario, iterations: int) -> None:
        self.scenario = scenario
        self.iterations = iterations
        cfg = load_config(overrides=list(scenario.overrides))
        self.simulation = ArmSimulation.from_config(cfg, 1.0 / scenario.rate_hz)
        em = self.simulation
        em.reset()
        gravity_n_m = np.array(em.plant.mj_data.qfrc_bias)  # at rest: G(q0)
        hold_ma = gravity_n_m / em.drives.torque_per_current_n_m_per_ma
        t = np.arange(iterations)[:, None] / scenario.rate_hz
        wiggle = 300.0 * np.sin(2.0 * np.pi * np.array([0.5, 0.7, 0.3, 0.9]) * t)
        self.commands: list[FloatArray] = list(hold_ma + wiggle)

    def run(self) -> float:
        """Time ``iterations`` cycles from a fresh reset [s per cycle]."""
        em = self.simulation
        em.reset()
        if self.scenario.world is not None:
            self.scenario.world(em)
        step = em.step_period
        truth = em.truth
        commands = self.commands
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            start = time.perf_counter_ns()
            if self.scenario.with_truth:
                for cmd in commands:
                    step(cmd)
                    truth()
            else:
                for cmd in commands:
                    step(cmd)
            elapsed_ns = time.perf_counter_ns() - start
        finally:
            if gc_was_enabled:
                gc.enable()
        return elapsed_ns * 1e-9 / len(commands)


def run(iterations: int, repeats: int) -> str:
    """Run every scenario ``repeats`` times, interleaved; return the Markdown section body."""
    benches = [Bench(s, iterations) for s in SCENARIOS]
    for b in benches:  # warm up
        b.run()
    samples: dict[str, list[float]] = {b.scenario.name: [] for b in benches}
    for _ in range(repeats):
        for b in benches:
            samples[b.scenario.name].append(1.0 / b.run())
    lines = [
        "Lock-step emulated cycles per second: one cycle = `ArmSimulation.step_period` (drive "
        "current path, MuJoCo steps of one control period at a 1 ms time step, world forces, "
        "sensor readings in protocol units); no bus, no controller. "
        f"{repeats} repeats x {iterations} cycles per scenario, interleaved, each from a "
        "fresh reset; median and min-max over the repeats; real-time factor = median cycles/s "
        "x control period.",
        "",
        "| scenario | median [cycles/s] | min-max [cycles/s] | median [us/cycle] "
        "| real-time factor |",
        "|---|---:|---:|---:|---:|",
    ]
    for b in benches:
        values = samples[b.scenario.name]
        median = statistics.median(values)
        lines.append(
            f"| {b.scenario.name} | {median:,.0f} | {min(values):,.0f}-{max(values):,.0f} "
            f"| {1e6 / median:.1f} | {median / b.scenario.rate_hz:.1f}x |"
        )
    lines += [
        "",
        machine_line("numpy", "mujoco"),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_plant",
        title="Emulated plant (tools/bench_plant.py)",
        doc=__doc__,
        run=run,
        default_iterations=5000,
        argv=argv,
    )


if __name__ == "__main__":
    raise SystemExit(main())
