"""Benchmark: the whole controller loop, lock-step and real time, against the plant alone.

Variants, each repeat interleaved with the others (the machine is shared; compare rows of
one run):

* ``loop``: :class:`~berthil.loop.controller.ControllerLoop` on a
  :class:`~berthil.session.LockstepSession` (drive client, virtual CAN bus, emulated
  drives, MuJoCo, state estimate, control law, safety) on the default experiment, at a
  1 kHz control period, no observer but the benchmark's clock: cycles per second of
  wall-clock time over the *running* cycles (from the 200th to the last before the stop;
  the stop's hold cycles run another law and are left out);
* ``loop + summary and status line``: with ``berthil run``'s per-cycle statistics
  (:class:`~berthil.loop.summary.RunStatistics`) and its status line (plain text: not a
  terminal);
* ``loop + berthil run's observers``: also the telemetry observer and the session log
  (:class:`~berthil.loop.telemetry.TelemetryObserver`, frame tap, telemetry process;
  Zenoh off, the log in a temporary folder);
* ``lock-step session alone``: the same session with fixed commands, no controller;
* ``plant alone``: ``ArmSimulation.step_period`` at the same period (as
  ``tools/bench_plant.py``), 10,000 steps right before and right after the loop variants of
  each repeat: the ratios are taken per repeat against the mean of the two, so that a
  change in the machine's load between repeats hits both sides of a ratio alike;
* ``breakdown``: the second and the third variant again with each part of the cycle
  timed (``perf_counter`` around each call; the timers' own cost is stated);
* ``replay``: the controller's parts alone on the feedback recorded in a loop run, cycle
  after cycle and with another session's cycle between two (cold caches).

``--realtime-s S`` adds a run on a :class:`~berthil.session.RealtimeSession` at 500 Hz
with the emulator in a thread for S seconds: late cycles (the session's deadline monitor).

The calibration is the stand-in the tests use (the emulator's true bridges and φ fitted
to its gravity), through the same estimator the result files give.

    python tools/bench_loop.py                      # lock-step and plant
    python tools/bench_loop.py --realtime-s 60      # + a 60 s real-time run
    python tools/bench_loop.py --write              # also update BENCHMARKS.md
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import gc
import io
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from benchlib import machine_line, write_section

from berthil.cli.run_cmd import _LiveStatus
from berthil.config import load_config
from berthil.control.trajectory import trajectory_from_config
from berthil.emulator import ArmSimulation
from berthil.loop.controller import ControllerLoop, LoopState
from berthil.loop.summary import RunStatistics
from berthil.loop.telemetry import TelemetryObserver
from berthil.model import ArmModel
from berthil.paths import REPO_ROOT
from berthil.session import LockstepSession, RealtimeSession
from berthil.telemetry.facade import Telemetry

sys.path.insert(0, str(REPO_ROOT / "tests"))
from loop_helpers import truth_estimator

FAST = ["bus.control_rate_hz=1000", "bus.accept_overload=true"]
WARM_UP_CYCLES = 200
PLANT_STEPS = 10_000
LOOP = "loop"
SUMMARY = "loop + summary and status line"
RUN = "loop + berthil run's observers (+ telemetry and log)"
PARTS = (
    "model terms (ctl.observe: X, J, G, dG/dq, M)",
    "state estimate (estimator.update)",
    "safety (3 checks)",
    "trajectory (X_r sample)",
    "control law (ctl.step)",
    "observer: summary (RunStatistics)",
    "observer: status line",
    "observer: telemetry (TelemetryObserver)",
    "session.step (+ telemetry frame tap)",
)


@dataclass(frozen=True)
class Rate:
    """One measurement: ``rate_hz`` = cycles / wall-clock time over the window (what the
    target is about), ``median_us`` = the median cycle (robust to the moments another
    process has the core)."""

    rate_hz: float
    median_us: float

    @classmethod
    def from_stamps(cls, stamps: Sequence[float], per_stamp: int = 1) -> Rate:
        """From ``perf_counter`` stamps ``per_stamp`` cycles apart."""
        d = np.diff(np.asarray(stamps))
        return cls(
            len(d) * per_stamp / float(stamps[-1] - stamps[0]),
            1e6 * float(np.median(d)) / per_stamp,
        )


class _CycleClock:
    """Observer: the wall-clock time of every running cycle from the WARM_UP_CYCLES-th on;
    switches ``timers`` on from there to the end of the running state."""

    def __init__(self, timers: _Timers | None = None) -> None:
        self.n = 0
        self.stamps: list[float] = []
        self.timers = timers

    def on_cycle(self, loop: ControllerLoop, fb: object, current_ma: object) -> None:
        if loop.state is not LoopState.RUNNING:
            return
        self.n += 1
        if self.n >= WARM_UP_CYCLES:
            self.stamps.append(time.perf_counter())
            if self.timers is not None:
                self.timers.on = True

    def on_state(self, loop: object, state: LoopState, reason: object) -> None:
        if state is not LoopState.RUNNING and self.timers is not None:
            self.timers.on = False

    @property
    def cycles(self) -> int:
        return len(self.stamps) - 1

    @property
    def rate(self) -> Rate:
        return Rate.from_stamps(self.stamps)


class _Timers:
    """Wall-clock time spent in wrapped calls while ``on`` [s], per label."""

    def __init__(self) -> None:
        self.on = False
        self.total: dict[str, float] = {}

    def wrap(self, obj: object, name: str, label: str) -> None:
        call: Callable[..., Any] = getattr(obj, name)
        self.total.setdefault(label, 0.0)
        total, clock = self.total, time.perf_counter

        def timed(*args: object) -> object:
            t = clock()
            out = call(*args)
            if self.on:
                total[label] += clock() - t
            return out

        setattr(obj, name, timed)


def _loop_rate(variant: str, cycles: int, timed: bool = False) -> tuple[Rate, dict[str, float]]:
    """Running cycles per second of one variant, and (``timed``) µs per cycle of each part."""
    overrides = [*FAST, "telemetry.zenoh.enabled=false"]
    model = ArmModel.from_mjcf()
    with tempfile.TemporaryDirectory() as folder:
        cfg = load_config(overrides=[*overrides, f"log.folder={folder}"])
        with LockstepSession.from_config(cfg) as session:
            tel = None
            observers: list[Any] = []
            limits = session.drives.current_limit_ma.tolist()
            if variant in (SUMMARY, RUN):
                stats = RunStatistics(limits)
                observers = [stats, _LiveStatus(stats, enabled=True)]
            if variant == RUN:
                tel = Telemetry.from_config(
                    cfg, clock=session.clock, joint_names=model.joint_names, seed=cfg.emulator.seed
                )
                session.add_frame_tap(tel.frame_tap)
                observers.insert(1, TelemetryObserver.for_session(tel, session))
            timers = _Timers() if timed else None
            clock = _CycleClock(timers)
            force = truth_estimator(cfg, session, model)
            trajectory = None
            if timers is not None:  # given, so that its sample can be timed (no path check)
                q0 = np.deg2rad(np.array(cfg.emulator.initial_position_deg))
                trajectory = trajectory_from_config(
                    cfg.controller.trajectory, model.position_ee_in_base(q0).tolist()
                )
            loop = ControllerLoop(
                session, model, cfg, force, observers=[*observers, clock], trajectory=trajectory
            )
            if timers is not None and trajectory is not None:
                _instrument(timers, loop, observers, trajectory)
            try:
                gc.collect()
                with contextlib.redirect_stdout(io.StringIO()):  # the status line's lines
                    loop.run(cycles * session.period_s)
            finally:
                if tel is not None:
                    tel.close()
    parts = {}
    if timers is not None:
        parts = {k: v / clock.cycles * 1e6 for k, v in timers.total.items()}
        parts["cycle"] = 1e6 / clock.rate.rate_hz
    return clock.rate, parts


def _instrument(
    timers: _Timers, loop: ControllerLoop, observers: Sequence[Any], trajectory: object
) -> None:
    (terms, estimate, safety, traj, law, summary, status, telemetry, session) = PARTS
    timers.wrap(loop.controller, "observe", terms)
    timers.wrap(loop.estimator, "update", estimate)
    for check in ("check_feedback", "check_state", "check_control"):
        timers.wrap(loop.safety, check, safety)
    timers.wrap(trajectory, "sample", traj)
    timers.wrap(loop.controller, "step", law)
    for obs in observers:
        label = {RunStatistics: summary, _LiveStatus: status, TelemetryObserver: telemetry}
        timers.wrap(obs, "on_cycle", label[type(obs)])
    timers.wrap(loop.session, "step", session)


def _timer_cost_us(n: int = 20000) -> float:
    """What one wrapped call adds [µs] (a wrapped no-op against the bare no-op)."""

    class Target:
        def call(self) -> None:
            pass

    target = Target()
    bare = target.call
    start = time.perf_counter()
    for _ in range(n):
        bare()
    t_bare = time.perf_counter() - start
    timers = _Timers()
    timers.on = True
    timers.wrap(target, "call", "x")
    wrapped = target.call
    start = time.perf_counter()
    for _ in range(n):
        wrapped()
    return (time.perf_counter() - start - t_bare) / n * 1e6


class _Recorder:
    """Observer: every running cycle's run time [s] and a copy of its feedback."""

    def __init__(self) -> None:
        self.feedback: list[tuple[float, Any]] = []

    def on_cycle(self, loop: ControllerLoop, fb: object, current_ma: object) -> None:
        if loop.state is LoopState.RUNNING:
            self.feedback.append((loop.t_run_s, copy.deepcopy(fb)))

    def on_state(self, *args: object) -> None:
        pass


REPLAY_PARTS = ("model terms", "state estimate", "safety (3 checks)", "trajectory", "control law")


def replay_parts(cycles: int, repeats: int) -> dict[str, dict[str, float]]:
    """The controller's parts on recorded feedback, without the session: per part, the
    median per cycle [µs] (median of the repeats), ``warm`` (cycle after cycle) and
    ``cold`` (a cycle of another lock-step session between two: the caches as the loop
    leaves them)."""
    cfg = load_config(overrides=FAST)
    model = ArmModel.from_mjcf()
    rec = _Recorder()
    with LockstepSession.from_config(cfg) as session:
        force = truth_estimator(cfg, session, model)
        ControllerLoop(session, model, cfg, force, observers=[rec]).run(cycles * session.period_s)
        feedback = rec.feedback[WARM_UP_CYCLES:]
        other = load_config(overrides=[*FAST, "bus.channel=bench-replay"])
        with LockstepSession.from_config(other) as between:
            fb0 = between.start()  # the start pose: its gravity holds it
            hold = model.gravity(fb0.q_rad) / between.drives.torque_per_current_n_m_per_ma
            out: dict[str, dict[str, list[float]]] = {"warm": {}, "cold": {}}
            for _ in range(repeats):
                for mode, step in (("warm", None), ("cold", lambda: between.step(hold))):
                    loop = ControllerLoop(session, model, cfg, force)
                    for k, v in _replay(loop, cfg, model, feedback, step).items():
                        out[mode].setdefault(k, []).append(v)
    return {m: {k: statistics.median(v) for k, v in p.items()} for m, p in out.items()}


def _replay(
    loop: ControllerLoop,
    cfg: Any,
    model: ArmModel,
    feedback: Sequence[tuple[float, Any]],
    between: Callable[[], object] | None,
) -> dict[str, float]:
    ctl, est, safety = loop.controller, loop.estimator, loop.safety
    q0 = feedback[0][1].q_rad
    ctl.reset(q0)
    est.reset()
    safety.reset()
    traj = trajectory_from_config(cfg.controller.trajectory, model.position_ee_in_base(q0).tolist())
    clock = time.perf_counter_ns
    times: list[list[int]] = [[] for _ in REPLAY_PARTS]
    gc.collect()
    for t_r, fb in feedback:
        if between is not None:
            between()
        t0 = clock()
        safety.check_feedback(fb)
        terms = ctl.observe(fb.q_rad)
        t1 = clock()
        est.update(fb, terms)
        t2 = clock()
        safety.check_state(fb, est.f_ext_n)
        t3 = clock()
        x_r, xd_r, xdd_r = traj.sample(t_r)
        t4 = clock()
        ctl.step(fb.q_rad, fb.v_rad_s, x_r, xd_r, xdd_r, est.f_ext_n)
        t5 = clock()
        safety.check_control(fb, ctl)
        t6 = clock()
        for i, dt in enumerate((t1 - t0, t2 - t1, t3 - t2 + t6 - t5, t4 - t3, t5 - t4)):
            times[i].append(dt)
    return {k: statistics.median(v) * 1e-3 for k, v in zip(REPLAY_PARTS, times, strict=True)}


def session_rate(cycles: int) -> Rate:
    """The lock-step session alone: the same cycle with fixed commands, no controller."""
    cfg = load_config(overrides=FAST)
    with LockstepSession.from_config(cfg) as session:
        fb = session.start()
        hold = ArmModel.from_mjcf().gravity(fb.q_rad) / session.drives.torque_per_current_n_m_per_ma
        for _ in range(WARM_UP_CYCLES):
            session.step(hold)
        clock = time.perf_counter
        stamps = [clock()]
        for _ in range(cycles - WARM_UP_CYCLES):
            session.step(hold)
            stamps.append(clock())
        return Rate.from_stamps(stamps)


def plant_rate(cycles: int, block: int = 10) -> Rate:
    """``ArmSimulation.step_period`` alone (stamps every ``block`` steps)."""
    cfg = load_config(overrides=FAST)
    em = ArmSimulation.from_config(cfg, 0.001)
    em.reset()
    hold = np.array(em.plant.mj_data.qfrc_bias) / em.drives.torque_per_current_n_m_per_ma
    commands = list(hold + np.zeros((cycles, 4)))
    step, clock = em.step_period, time.perf_counter
    stamps = [clock()]
    for k in range(0, cycles - block + 1, block):
        for cmd in commands[k : k + block]:
            step(cmd)
        stamps.append(clock())
    return Rate.from_stamps(stamps, block)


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


def _row(name: str, rates: Sequence[Rate], ratios: Sequence[tuple[float, float]] | None) -> str:
    hz = [r.rate_hz for r in rates]
    med_us = statistics.median(r.median_us for r in rates)
    cells = (
        f"| {name} | {statistics.median(hz):,.0f} | {min(hz):,.0f}-{max(hz):,.0f} | {med_us:.1f} |"
    )
    if ratios is None:
        return cells + " | |"
    by_rate = [a for a, _ in ratios]
    by_median = [b for _, b in ratios]
    return (
        cells + f" {statistics.median(by_rate):.3f} ({min(by_rate):.3f}-{max(by_rate):.3f})"
        f" | {statistics.median(by_median):.3f} ({min(by_median):.3f}-{max(by_median):.3f}) |"
    )


def run(cycles: int, repeats: int, realtime_s: float) -> str:
    _loop_rate(LOOP, WARM_UP_CYCLES + 100)  # warm up
    plant_rate(PLANT_STEPS)
    rates: dict[str, list[Rate]] = {LOOP: [], SUMMARY: [], RUN: [], "session": [], "plant": []}
    ratios: dict[str, list[tuple[float, float]]] = {LOOP: [], SUMMARY: [], RUN: [], "session": []}
    parts: dict[str, dict[str, list[float]]] = {SUMMARY: {}, RUN: {}}
    for _ in range(repeats):
        before = plant_rate(PLANT_STEPS)
        for variant in (LOOP, SUMMARY, RUN):
            rates[variant].append(_loop_rate(variant, cycles)[0])
        rates["session"].append(session_rate(cycles))
        after = plant_rate(PLANT_STEPS)
        plant = Rate(
            0.5 * (before.rate_hz + after.rate_hz), 0.5 * (before.median_us + after.median_us)
        )
        rates["plant"].append(plant)
        for variant, out in ratios.items():
            r = rates[variant][-1]
            out.append((r.rate_hz / plant.rate_hz, plant.median_us / r.median_us))
        for variant in (SUMMARY, RUN):
            for k, v in _loop_rate(variant, cycles, timed=True)[1].items():
                parts[variant].setdefault(k, []).append(v)
    loop_us = statistics.median(r.median_us for r in rates[LOOP])
    sess_us = statistics.median(r.median_us for r in rates["session"])
    ratio = {k: statistics.median(a for a, _ in v) for k, v in ratios.items()}
    ratio_med = {k: statistics.median(b for _, b in v) for k, v in ratios.items()}
    part = {var: {k: statistics.median(v) for k, v in p.items()} for var, p in parts.items()}
    for p in part.values():
        p["rest"] = p["cycle"] - sum(p.get(k, 0.0) for k in PARTS)
        p["controller"] = sum(p[k] for k in PARTS[:5])
        p["observers"] = sum(p.get(k, 0.0) for k in PARTS[5:8])
    wrap_us = _timer_cost_us()
    replay = replay_parts(cycles, repeats)

    def cells(key: str) -> str:
        return " | ".join(f"{part[v][key]:.1f}" if key in part[v] else "-" for v in (SUMMARY, RUN))

    lines = [
        "The whole controller loop: drive client, python-can virtual bus, emulated drives and "
        "MuJoCo, state estimate, control law, safety (`ControllerLoop` on `LockstepSession`, "
        "default experiment, 1 kHz period; the running cycles after the 200th), with and "
        "without `berthil run`'s observers, against the same session with fixed commands and "
        f"`ArmSimulation.step_period` alone at the same period; {repeats} repeats x {cycles} "
        "cycles, every variant once per repeat, interleaved; median and min-max.",
        "",
        "Rate: cycles over wall-clock time of each repeat's window (median, min-max of the "
        "repeats); median cycle: the median of the cycles' durations (median of the repeats; "
        "robust to the moments another process has the core). Ratios to the plant per "
        "repeat, against the plant measured right before and after the loop variants "
        "(median, min-max of the repeats).",
        "",
        "| variant | rate [cycles/s] | min-max [cycles/s] | median cycle [us] "
        "| / plant, rates | / plant, median cycles |",
        "|---|---:|---:|---:|---:|---:|",
        _row(f"lock-step {LOOP}", rates[LOOP], ratios[LOOP]),
        _row(f"lock-step {SUMMARY}", rates[SUMMARY], ratios[SUMMARY]),
        _row(f"lock-step {RUN}", rates[RUN], ratios[RUN]),
        _row("lock-step session alone (fixed commands)", rates["session"], ratios["session"]),
        _row("plant alone", rates["plant"], None),
        "",
        f"**Loop / plant: {ratio[LOOP]:.3f}x** by rates, {ratio_med[LOOP]:.3f}x by median "
        "cycles (target >= 0.12x, set when the plant ran 25,000 cycles/s: ~3000 loop "
        f"cycles/s). The session alone is {ratio['session']:.3f}x ({ratio_med['session']:.3f}x "
        "by median cycles): the most a loop on this session could reach with a controller "
        "that cost nothing. The controller side of the bare loop (median cycles, loop minus "
        f"session alone): {loop_us - sess_us:.0f} us of {loop_us:.0f} us.",
        "",
        "Where a cycle goes: the second and the third variant run again with every part "
        f"timed, interleaved with the rest, median of the {repeats} repeats [us/cycle]; each "
        f"timed call adds ~{wrap_us:.2f} us (10-11 calls per cycle), in the whole cycle and "
        "in the rest. With the telemetry process running, the parts of the cycle compete with "
        "it for the machine's two cores.",
        "",
        f"| part | {SUMMARY} | {RUN} |",
        "|---|---:|---:|",
        *(f"| {k} | {cells(k)} |" for k in PARTS),
        f"| loop's own code, the clock observer, the timers (the rest) | {cells('rest')} |",
        f"| **controller side** (terms, estimate, safety, trajectory, law) "
        f"| **{part[SUMMARY]['controller']:.1f}** | {part[RUN]['controller']:.1f} |",
        f"| observers | {cells('observers')} |",
        f"| whole cycle (timed run) | {cells('cycle')} |",
        "",
        "The controller's parts alone, replayed on the feedback recorded in a loop run (the "
        "same cycles, no session, no timer wrappers): median per cycle [us], median of "
        f"{repeats} repeats; *warm*: cycle after cycle; *cold*: a cycle of another lock-step "
        "session between two controller cycles, leaving the caches as the loop does.",
        "",
        "| part | warm | cold |",
        "|---|---:|---:|",
        *(f"| {k} | {replay['warm'][k]:.1f} | {replay['cold'][k]:.1f} |" for k in REPLAY_PARTS),
        f"| **controller side** | **{sum(replay['warm'].values()):.1f}** "
        f"| **{sum(replay['cold'].values()):.1f}** |",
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
