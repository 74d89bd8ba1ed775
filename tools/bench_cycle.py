"""Benchmark: the lock-step control cycle (master + emulator) beside the plant alone.

For each control rate (1 kHz and the default 500 Hz), side by side in one run:

* ``plant alone``: ``ArmSimulation.step_period`` (drive current path, MuJoCo steps,
  world, sensors): no bus, no drives, no master.
* ``lock-step cycle``: :meth:`LockstepSession.step <berthil.session.LockstepSession.step>`,
  the whole cycle in one thread: 4 RPDO1 commands and a SYNC on a python-can
  ``virtual`` channel, the emulated drives handle them (watchdog, limits, physics
  step), 4 TPDO1 (+ 4 TPDO2 every 50th) back, the master checks and collects them
  into a ``FeedbackSet``.
* ``+ stand-in controller (50 us)``: the same with a controller that spins 50 us
  per cycle before returning its commands.
* ``+ stand-in scaled to this machine``: the same with a controller that costs what
  50 us cost where the targets were set: 50 us x this machine's plant-alone time / the
  plant alone's time there (24,770 cycles/s). Not a target of the issue, which fixed
  50 us; beside it because the plant alone now runs 2-2.5x faster, so a fixed 50 us
  weighs 2-2.5x more in the ratio than it did.

Every variant runs the same precomputed commands (gravity compensation at the start
pose plus slow sinusoids of a few hundred mA), ``repeats`` times ``iterations``
cycles, interleaved repeat by repeat so that the noise of a shared machine hits them
alike; median and min-max over the repeats; *ratio* = median cycles/s / the plant
alone's median at the same rate (the acceptance figures: >= 0.2 without a
controller, >= 0.14 with the stand-in).

Then one long lock-step run (``--long-cycles``, default 10^5 at 500 Hz, no fault
injected) counts degraded cycles: the emulator answers every SYNC, so there must
be none.

    python tools/bench_cycle.py               # print the Markdown section
    python tools/bench_cycle.py --write       # also update BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
import uuid
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from benchlib import bench_main, machine_line

from berthil.config import BerthilConfig, load_config
from berthil.emulator.simulation import ArmSimulation
from berthil.session import LockstepSession

RATES_HZ = (1000.0, 500.0)
CONTROLLER_COST_S = 50e-6
# The plant alone ran 24,770 cycles/s on the machine the targets were set on; a
# controller that costs 50 us there costs 50 us x (plant here / plant there) here.
REFERENCE_PLANT_S = 1.0 / 24_770
LONG_CYCLES = 100_000
LONG_RATE_HZ = 500.0
FloatArray = npt.NDArray[np.float64]


def make_config(rate_hz: float) -> BerthilConfig:
    return load_config(
        overrides=[
            f"bus.control_rate_hz={rate_hz:g}",
            "bus.accept_overload=true",  # 1 kHz exceeds the bus-load limit; a virtual bus has none
            f"bus.channel=bench{uuid.uuid4().hex[:10]}",
        ]
    )


def make_commands(cfg: BerthilConfig, iterations: int) -> list[FloatArray]:
    """Gravity compensation at the start pose plus slow sinusoids [mA], one row per cycle."""
    em = ArmSimulation.from_config(cfg)
    hold_ma = np.array(em.plant.mj_data.qfrc_bias) / em.drives.torque_per_current_n_m_per_ma
    rate = cfg.bus.control_rate_hz
    t = np.arange(iterations)[:, None] / rate
    wiggle = 300.0 * np.sin(2.0 * np.pi * np.array([0.5, 0.7, 0.3, 0.9]) * t)
    return list(np.clip(hold_ma + wiggle, -3000.0, 3000.0))


def spin(duration_s: float) -> None:
    """Burn ``duration_s`` of CPU, as a controller would."""
    end = time.perf_counter() + duration_s
    while time.perf_counter() < end:
        pass


def timed(step: Callable[[FloatArray], object], commands: list[FloatArray]) -> float:
    """Seconds per call of ``step`` over ``commands``, garbage collection off."""
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter_ns()
        for cmd in commands:
            step(cmd)
        elapsed_ns = time.perf_counter_ns() - start
    finally:
        if gc_was_enabled:
            gc.enable()
    return elapsed_ns * 1e-9 / len(commands)


class Variant:
    name = ""

    def __init__(self, rate_hz: float, commands: list[FloatArray]) -> None:
        self.rate_hz = rate_hz
        self.commands = commands

    def run(self) -> float:
        raise NotImplementedError

    def close(self) -> None:
        pass


class PlantAlone(Variant):
    name = "plant alone"

    def __init__(self, rate_hz: float, commands: list[FloatArray]) -> None:
        super().__init__(rate_hz, commands)
        self.simulation = ArmSimulation.from_config(make_config(rate_hz))

    def run(self) -> float:
        self.simulation.reset()
        return timed(self.simulation.step_period, self.commands)


class Cycle(Variant):
    def __init__(
        self,
        rate_hz: float,
        commands: list[FloatArray],
        controller_s: float,
        *,
        scaled: bool = False,
    ) -> None:
        super().__init__(rate_hz, commands)
        self.controller_s = controller_s
        self.scaled = scaled
        self.name = self._name()
        self.session = LockstepSession.from_config(make_config(rate_hz))
        self.session.start()

    def _name(self) -> str:
        if not self.controller_s:
            return "lock-step cycle"
        if self.scaled:
            return (
                f"+ stand-in scaled to this machine ({self.controller_s * 1e6:.1f} us"
                f" = {CONTROLLER_COST_S * 1e6:.0f} us x plant here / plant then)"
            )
        return f"+ stand-in controller ({self.controller_s * 1e6:.0f} us)"

    def scale_to(self, plant_s: float) -> None:
        """Set the stand-in's cost from this machine's plant-alone time ``plant_s``."""
        self.controller_s = CONTROLLER_COST_S * plant_s / REFERENCE_PLANT_S
        self.name = self._name()

    def run(self) -> float:
        step = self.session.step
        if self.controller_s:
            cost = self.controller_s

            def with_controller(cmd: FloatArray) -> object:
                spin(cost)
                return step(cmd)

            seconds = timed(with_controller, self.commands)
        else:
            seconds = timed(step, self.commands)
        if self.session.health().degraded_cycles:
            raise RuntimeError(f"{self.name}: degraded cycles in lock-step")
        return seconds

    def close(self) -> None:
        self.session.close()


def long_run(cycles: int) -> tuple[int, int, float]:
    """(cycles, degraded cycles, cycles/s) of one lock-step run of ``cycles`` at 500 Hz."""
    cfg = make_config(LONG_RATE_HZ)
    commands = make_commands(cfg, 1000)
    with LockstepSession.from_config(cfg) as session:
        session.start()
        start = time.perf_counter()
        for k in range(cycles):
            session.step(commands[k % 1000])
        elapsed = time.perf_counter() - start
        health = session.health()
    return cycles, health.degraded_cycles, cycles / elapsed


def run(iterations: int, repeats: int, long_cycles: int = LONG_CYCLES) -> str:
    """Run every variant ``repeats`` times, interleaved; return the Markdown section body."""
    variants: list[Variant] = []
    for rate in RATES_HZ:
        commands = make_commands(make_config(rate), iterations)
        variants += [
            PlantAlone(rate, commands),
            Cycle(rate, commands, 0.0),
            Cycle(rate, commands, CONTROLLER_COST_S),
            Cycle(rate, commands, CONTROLLER_COST_S, scaled=True),
        ]
    samples: dict[int, list[float]] = {id(v): [] for v in variants}
    try:
        plant_s = 0.0
        for v in variants:  # warm up; the scaled stand-in takes the plant's time from it
            if isinstance(v, PlantAlone):
                plant_s = statistics.median(v.run() for _ in range(3))
            elif isinstance(v, Cycle) and v.scaled:
                v.scale_to(plant_s)
            v.run()
        for _ in range(repeats):
            for v in variants:
                samples[id(v)].append(1.0 / v.run())
    finally:
        for v in variants:
            v.close()
    lines = [
        "Lock-step cycles per second: *plant alone* = `ArmSimulation.step_period` (physics, "
        "drives' current path, sensors; no bus); *lock-step cycle* = `LockstepSession.step` "
        "(4 RPDO1 + SYNC on a python-can `virtual` channel, the emulated drives and the "
        "physics step, 4 TPDO1 (+ TPDO2 every 50th) back, checked and collected by the "
        "master into a `FeedbackSet`, all in one thread); *+ stand-in controller* = the same "
        f"with {CONTROLLER_COST_S * 1e6:.0f} us of busy CPU per cycle; *scaled to this machine*: "
        f"the same with 50 us x this machine's plant-alone time (warm-up) / "
        f"{REFERENCE_PLANT_S * 1e6:.1f} us, the plant alone's time where the targets were set "
        "(24,770 cycles/s): a controller costing 50 us there. "
        f"{repeats} repeats x "
        f"{iterations} cycles per variant, interleaved; median and min-max over the repeats; "
        "ratio = median / the plant alone's median at the same rate (targets: >= 0.2 without, "
        ">= 0.14 with the stand-in controller; the scaled one is not in the issue).",
        "",
        "| rate | variant | median [cycles/s] | min-max [cycles/s] | median [us/cycle] "
        "| ratio to plant alone |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    plant = 0.0
    for v in variants:
        values = samples[id(v)]
        median = statistics.median(values)
        if isinstance(v, PlantAlone):
            plant = median
        lines.append(
            f"| {v.rate_hz:g} Hz | {v.name} | {median:,.0f} | {min(values):,.0f}-"
            f"{max(values):,.0f} | {1e6 / median:.1f} | {median / plant:.3f} |"
        )
    if long_cycles:
        cycles, degraded, rate = long_run(long_cycles)
        lines += [
            "",
            f"Long lock-step run, no fault injected: {cycles:,} cycles at {LONG_RATE_HZ:g} Hz,"
            f" **{degraded} degraded** ({rate:,.0f} cycles/s over the run).",
        ]
    lines += ["", machine_line("python-can", "canopen", "numpy", "mujoco")]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--long-cycles",
        type=int,
        default=LONG_CYCLES,
        help="cycles of the long run that counts degraded cycles (0: skip it)",
    )


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_cycle",
        title="Lock-step control cycle (tools/bench_cycle.py)",
        doc=__doc__,
        run=lambda iterations, repeats, args: run(iterations, repeats, args.long_cycles),
        default_iterations=2000,
        argv=argv,
        add_arguments=add_arguments,
    )


if __name__ == "__main__":
    raise SystemExit(main())
