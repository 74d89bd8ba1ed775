"""Benchmark: the whole controller loop, lock-step and real time, against the plant alone.

* ``lock-step loop``: :class:`~berthil.loop.controller.ControllerLoop` on a
  :class:`~berthil.session.LockstepSession` (drive client, virtual CAN bus, emulated
  drives, MuJoCo, state estimate, control law, safety) on the default experiment, at a
  1 kHz control period: cycles per second of wall-clock time, measured between the 200th
  and the last cycle of each repeat;
* ``plant alone``: ``ArmSimulation.step_period`` at the same period (as
  ``tools/bench_plant.py``), interleaved with the loop repeats;
* ``real time`` (``--realtime-s S``): the loop on a
  :class:`~berthil.session.RealtimeSession` at 500 Hz with the emulator in a thread for S
  seconds: late cycles (the session's deadline monitor).

The calibration is the stand-in the tests use (the emulator's true bridges and φ fitted
to its gravity), through the same estimator the result files give.

    python tools/bench_loop.py                      # lock-step and plant
    python tools/bench_loop.py --realtime-s 60      # + a 60 s real-time run
    python tools/bench_loop.py --write              # also update BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import time

import numpy as np
from benchlib import machine_line, write_section

from berthil.config import load_config
from berthil.emulator import ArmSimulation
from berthil.loop.controller import ControllerLoop
from berthil.model import ArmModel
from berthil.paths import REPO_ROOT
from berthil.session import LockstepSession, RealtimeSession

sys.path.insert(0, str(REPO_ROOT / "tests"))
from loop_helpers import truth_estimator

FAST = ["bus.control_rate_hz=1000", "bus.accept_overload=true"]
WARM_UP_CYCLES = 200


class _CycleClock:
    """Observer: wall-clock time of cycle WARM_UP_CYCLES and of the last cycle."""

    def __init__(self) -> None:
        self.n = 0
        self.t_first = 0.0
        self.t_last = 0.0

    def on_cycle(self, loop: object, fb: object, current_ma: object) -> None:
        self.n += 1
        if self.n == WARM_UP_CYCLES:
            self.t_first = time.perf_counter()
        self.t_last = time.perf_counter()

    def on_state(self, *args: object) -> None:
        pass

    @property
    def rate_hz(self) -> float:
        return (self.n - WARM_UP_CYCLES) / (self.t_last - self.t_first)


def lockstep_rate(cycles: int) -> float:
    cfg = load_config(overrides=FAST)
    model = ArmModel.from_mjcf()
    with LockstepSession.from_config(cfg) as session:
        clock = _CycleClock()
        loop = ControllerLoop(
            session, model, cfg, truth_estimator(cfg, session, model), observers=[clock]
        )
        gc.collect()
        loop.run(cycles * session.period_s)
    return clock.rate_hz


def session_rate(cycles: int) -> float:
    """The lock-step session alone: the same cycle with fixed commands, no controller."""
    cfg = load_config(overrides=FAST)
    with LockstepSession.from_config(cfg) as session:
        fb = session.start()
        hold = ArmModel.from_mjcf().gravity(fb.q_rad) / session.drives.torque_per_current_n_m_per_ma
        for _ in range(WARM_UP_CYCLES):
            session.step(hold)
        start = time.perf_counter()
        for _ in range(cycles - WARM_UP_CYCLES):
            session.step(hold)
        return (cycles - WARM_UP_CYCLES) / (time.perf_counter() - start)


def plant_rate(cycles: int) -> float:
    cfg = load_config(overrides=FAST)
    em = ArmSimulation.from_config(cfg, 0.001)
    em.reset()
    hold = np.array(em.plant.mj_data.qfrc_bias) / em.drives.torque_per_current_n_m_per_ma
    commands = list(hold + np.zeros((cycles, 4)))
    step = em.step_period
    start = time.perf_counter()
    for cmd in commands:
        step(cmd)
    return cycles / (time.perf_counter() - start)


def realtime_run(seconds: float) -> dict[str, float]:
    cfg = load_config()
    model = ArmModel.from_mjcf()
    em_cfg = LockstepSession.from_config(cfg)  # only for the stand-in calibration's truth
    with em_cfg:
        force = truth_estimator(cfg, em_cfg, model)
    with RealtimeSession.from_config(cfg, emulator="thread") as session:
        loop = ControllerLoop(session, model, cfg, force)
        result = loop.run(seconds)
        stats = session.deadline_stats()
    return {
        "cycles": float(stats.cycles),
        "late": float(stats.late_cycles),
        "late_fraction": stats.late_fraction,
        "p99_ms": stats.lateness_p99_s * 1e3,
        "max_ms": stats.lateness_max_s * 1e3,
        "threshold_ms": stats.late_threshold_s * 1e3,
        "stop": result.stop_reason.cause.value,  # type: ignore[dict-item]
    }


def run(cycles: int, repeats: int, realtime_s: float) -> str:
    lockstep_rate(WARM_UP_CYCLES + 100)  # warm up
    plant_rate(500)
    loops, sessions, plants = [], [], []
    for _ in range(repeats):
        loops.append(lockstep_rate(cycles))
        sessions.append(session_rate(cycles))
        plants.append(plant_rate(cycles))
    loop_med, plant_med = statistics.median(loops), statistics.median(plants)
    sess_med = statistics.median(sessions)
    lines = [
        "The whole controller loop: drive client, python-can virtual bus, emulated drives and "
        "MuJoCo, state estimate, control law, safety (`ControllerLoop` on `LockstepSession`, "
        "default experiment, 1 kHz period), against the same session with fixed commands and "
        "`ArmSimulation.step_period` alone at the same period; "
        f"{repeats} repeats x {cycles} cycles, interleaved; median and min-max.",
        "",
        "| variant | median [cycles/s] | min-max [cycles/s] | median [us/cycle] |",
        "|---|---:|---:|---:|",
        f"| lock-step loop | {loop_med:,.0f} | {min(loops):,.0f}-{max(loops):,.0f} "
        f"| {1e6 / loop_med:.0f} |",
        f"| lock-step session alone (fixed commands) | {sess_med:,.0f} "
        f"| {min(sessions):,.0f}-{max(sessions):,.0f} | {1e6 / sess_med:.0f} |",
        f"| plant alone | {plant_med:,.0f} | {min(plants):,.0f}-{max(plants):,.0f} "
        f"| {1e6 / plant_med:.1f} |",
        "",
        f"Loop / plant: **{loop_med / plant_med:.3f}x** (target >= 0.12x, set when the plant "
        "ran 25,000 cycles/s: ~3000 loop cycles/s); the controller's share of a loop cycle "
        f"(estimate, law, safety): {1e6 / loop_med - 1e6 / sess_med:.0f} us of "
        f"{1e6 / loop_med:.0f} us.",
    ]
    if realtime_s > 0.0:
        rt = realtime_run(realtime_s)
        lines += [
            "",
            f"Real time, {realtime_s:g} s at 500 Hz, emulator in a thread: {rt['cycles']:.0f} "
            f"cycles, **{rt['late']:.0f} late ({rt['late_fraction'] * 100:.3f} %)** "
            f"(later than {rt['threshold_ms']:.2f} ms; target <= 0.1 %), lateness p99 "
            f"{rt['p99_ms']:.3f} ms, max {rt['max_ms']:.2f} ms; ended: {rt['stop']}.",
        ]
    lines += ["", machine_line("numpy", "pin", "mujoco", "python-can")]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=3000, help="cycles per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--realtime-s", type=float, default=0.0, help="also a real-time run")
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args(argv)
    if args.iterations <= WARM_UP_CYCLES or args.repeats < 1:
        parser.error(f"--iterations must exceed {WARM_UP_CYCLES}, --repeats >= 1")
    body = run(args.iterations, args.repeats, args.realtime_s)
    print(body)
    if args.write:
        write_section(
            REPO_ROOT / "BENCHMARKS.md", "bench_loop", "Controller loop (tools/bench_loop.py)", body
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
