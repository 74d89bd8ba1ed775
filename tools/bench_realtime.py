"""Benchmark: deadlines of the real-time session (late cycles, lateness percentiles).

Runs :class:`~berthil.session.RealtimeSession` (a control thread paced by a
monotonic deadline, ``MonotonicClock``) with a cheap stand-in controller (gravity
hold at the start pose plus slow sinusoids, precomputed) and reports, per variant,
what its deadline monitor saw: *lateness* = clock time a SYNC went out minus its
deadline; a cycle is *late* above ``session.late_threshold_fraction`` of the period.
Targets (issue 7): <= 0.1 % late, p99 lateness <= 200 us.

Variants (interleaved, ``repeats`` segments of ``iterations`` cycles each, a fresh
session per segment; the figures pool all segments of a variant):

* emulator in a thread of this process (``--emulator thread``, default) with
  Python's default GIL switch interval (5 ms) and the default scheduler, with the
  session's ``session.gil_switch_interval_s`` and the default scheduler
  (``session.realtime_priority=null``), and with the session's defaults (that switch
  interval and ``SCHED_FIFO`` at ``session.realtime_priority`` for the control and the
  emulator thread, :mod:`berthil.scheduling`); then with one more Python thread that
  never blocks (a stand-in for telemetry encoding): a thread holding the interpreter
  lock keeps the control thread from running after its wake-up for up to one switch
  interval;
* a reference row: a thread that only sleeps to the same deadlines, with the session's
  scheduling, no bus and no emulator: how late this machine wakes a thread at all;
* ``--emulator external``: the drives are another process on the bus profile given
  with ``-c`` (e.g. a cross-process bus, or SocketCAN with real drives);
  ``--spawn-emulator`` starts ``berthil emulate --mode realtime`` with the same
  config in a subprocess for the run.

Default: 3 x 10,000 cycles = 60 s per variant at 500 Hz.

    python tools/bench_realtime.py                         # print the Markdown section
    python tools/bench_realtime.py --write                 # also update BENCHMARKS.md
    python tools/bench_realtime.py --emulator external --spawn-emulator \\
        -c config/hardware/PROFILE.yaml --set bus.control_rate_hz=1000 --iterations 20000
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from benchlib import bench_main, machine_line

from berthil.bus import BusError, open_bus
from berthil.clock import MonotonicClock
from berthil.config import BerthilConfig, load_config
from berthil.driver import DriverError
from berthil.emulator.simulation import ArmSimulation
from berthil.paths import REPO_ROOT
from berthil.scheduling import RealtimePhase, emulator_priority, restore, set_realtime
from berthil.session import DeadlineMonitor, RealtimeSession

FloatArray = npt.NDArray[np.float64]
SPAWN_WAIT_S = 60.0
"""Longest wait for a spawned emulator process to put its first heartbeat on the bus [s]."""


@dataclass
class Variant:
    name: str
    overrides: tuple[str, ...]
    lateness_s: list[FloatArray]
    busy_thread: bool = False
    sleeper: bool = False
    pair: bool = False
    failed_starts: int = 0
    cycles: int = 0
    late: int = 0
    overruns: int = 0
    degraded: int = 0
    faults: int = 0
    max_s: float = 0.0

    def add(self, monitor: DeadlineMonitor) -> None:
        """Pool one segment's deadlines."""
        stats = monitor.stats()
        self.lateness_s.append(monitor.samples())
        self.cycles += stats.cycles
        self.late += stats.late_cycles
        self.overruns += stats.overruns
        self.max_s = max(self.max_s, stats.lateness_max_s)


def make_config(args: argparse.Namespace, overrides: tuple[str, ...] = ()) -> BerthilConfig:
    extra = [] if args.emulator == "external" else [f"bus.channel=rt{uuid.uuid4().hex[:10]}"]
    return load_config(args.config, [*extra, *args.set, *overrides])


def make_commands(cfg: BerthilConfig, iterations: int) -> list[FloatArray]:
    """Gravity compensation at the start pose plus slow sinusoids [mA], one row per cycle."""
    em = ArmSimulation.from_config(cfg)
    hold_ma = np.array(em.plant.mj_data.qfrc_bias) / em.drives.torque_per_current_n_m_per_ma
    t = np.arange(iterations)[:, None] / cfg.bus.control_rate_hz
    wiggle = 100.0 * np.sin(2.0 * np.pi * np.array([0.5, 0.7, 0.3, 0.9]) * t)
    return list(np.clip(hold_ma + wiggle, -3000.0, 3000.0))


@contextlib.contextmanager
def spawned_emulator(args: argparse.Namespace, duration_s: float) -> Iterator[None]:
    """``berthil emulate --mode realtime`` with the same config, for ``duration_s``."""
    if not args.spawn_emulator:
        yield
        return
    cmd = [sys.executable, "-m", "berthil", "emulate", "--mode", "realtime"]
    for path in args.config:
        cmd += ["-c", path]
    for assignment in args.set:
        cmd += ["--set", assignment]
    cmd += ["--duration-s", f"{duration_s:g}"]
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.DEVNULL)
    try:
        yield
    finally:
        proc.terminate()
        proc.wait(10.0)


def wait_for_drives(cfg: BerthilConfig, timeout_s: float) -> None:
    """Until a heartbeat of a drive is on the bus (a spawned emulator takes a while, and
    on a cross-process bus its hub may not listen yet)."""
    heartbeats = {0x700 + n for n in cfg.bus.node_ids}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            bus = open_bus(cfg.bus, filters=False)
        except BusError:
            time.sleep(0.2)
            continue
        with bus:
            while time.monotonic() < deadline:
                msg = bus.recv(0.1)
                if msg is not None and msg.arbitration_id in heartbeats:
                    return
    raise TimeoutError(f"no drive heartbeat on {cfg.bus.interface}:{cfg.bus.channel}")


@contextlib.contextmanager
def busy_python_thread(on: bool) -> Iterator[None]:
    """A thread running pure Python without pause (a stand-in for telemetry encoding)."""
    if not on:
        yield
        return
    stop = threading.Event()

    def burn() -> None:
        x = 0
        while not stop.is_set():
            for k in range(1000):
                x ^= k

    thread = threading.Thread(target=burn, name="bench-busy", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


def floor_segment(v: Variant, cfg: BerthilConfig, iterations: int, *, pair: bool) -> None:
    """The machine's own floor, no bus, no emulator, no Python work: a thread scheduled as
    the session's control thread is, sleeping to the same deadlines.

    ``pair``: the floor of the session's two threads. After each wake-up the thread also
    wakes a second one scheduled as the emulator thread (one priority above), which
    answers at once, and waits for the answer as for feedback: a host stall of either CPU
    can then delay the control thread."""
    clock = MonotonicClock()
    period = 1.0 / cfg.bus.control_rate_hz
    timeout = cfg.driver.feedback_timeout_for(period)
    monitor = DeadlineMonitor(cfg.session.late_threshold_fraction * period, period)
    request, answer = threading.Event(), threading.Event()
    done = False

    def device() -> None:
        before = set_realtime(emulator_priority(cfg.session.realtime_priority), what="device")
        try:
            while True:
                request.wait()
                request.clear()
                if done:
                    return
                answer.set()
        finally:
            restore(before)

    thread = threading.Thread(target=device, name="floor-device", daemon=True)
    if pair:
        thread.start()
    try:
        with RealtimePhase(
            priority=cfg.session.realtime_priority,
            gil_switch_interval_s=cfg.session.gil_switch_interval_s,
            what="floor thread",
        ):
            t_next = clock.now_s()
            for _ in range(iterations):
                t_next += period
                clock.sleep_until(t_next)
                lateness = clock.now_s() - t_next
                if pair:
                    request.set()
                    answer.wait(timeout)
                    answer.clear()
                if monitor.record(lateness):
                    t_next = clock.now_s()
    finally:
        if pair:
            done = True
            request.set()
            thread.join(5.0)
    v.add(monitor)


def segment(v: Variant, args: argparse.Namespace, iterations: int) -> None:
    cfg = make_config(args, v.overrides)
    if v.sleeper or v.pair:
        floor_segment(v, cfg, iterations, pair=v.pair)
        return
    commands = make_commands(cfg, iterations)
    with (
        RealtimeSession.from_config(cfg, emulator=args.emulator) as session,
        busy_python_thread(v.busy_thread),
    ):
        try:
            session.start()
        except DriverError:  # the bring-up itself missed its deadlines: count it
            v.failed_starts += 1
            return
        step = session.step
        degraded = 0
        for cmd in commands:
            degraded += step(cmd).degraded
        v.add(session.deadline)
        v.degraded += degraded
        v.faults += len(session.client.faults)


def run(iterations: int, repeats: int, args: argparse.Namespace) -> str:
    base = make_config(args)
    rate = base.bus.control_rate_hz
    gil = base.session.gil_switch_interval_s
    if args.emulator == "thread":
        prio = base.session.realtime_priority
        fifo = f"SCHED_FIFO {prio}" if prio is not None else "default scheduler"
        gil_ms = f"{gil * 1e3:g} ms" if gil else "unchanged"
        other = ("session.realtime_priority=null",)
        variants = [
            Variant(
                f"a thread that only sleeps to the deadlines, {fifo} (the machine's floor)",
                (),
                [],
                sleeper=True,
            ),
            Variant(
                f"two threads that only hand over once a period, {fifo} (the floor of the "
                "session's control and emulator threads)",
                (),
                [],
                pair=True,
            ),
            Variant(
                "emulator thread, GIL switch 5 ms, default scheduler (Python's defaults)",
                ("session.gil_switch_interval_s=0.005", *other),
                [],
            ),
            Variant(f"emulator thread, GIL switch {gil_ms}, default scheduler", other, []),
            Variant(f"emulator thread, GIL switch {gil_ms}, {fifo} (session defaults)", (), []),
            Variant(
                "+ a busy Python thread, GIL switch 5 ms, default scheduler",
                ("session.gil_switch_interval_s=0.005", *other),
                [],
                busy_thread=True,
            ),
            Variant(
                f"+ a busy Python thread, GIL switch {gil_ms}, {fifo} (session defaults)",
                (),
                [],
                busy_thread=True,
            ),
        ]
    else:
        prio = base.session.realtime_priority
        fifo = f"SCHED_FIFO {prio}" if prio is not None else "default scheduler"
        variants = [
            Variant(
                f"a thread that only sleeps to the deadlines, {fifo} (the machine's floor)",
                (),
                [],
                sleeper=True,
            ),
            Variant(f"external emulator ({base.bus.interface}:{base.bus.channel})", (), []),
        ]
    total_s = len(variants) * repeats * iterations / rate + 60.0
    with spawned_emulator(args, total_s):
        if args.spawn_emulator:
            wait_for_drives(base, SPAWN_WAIT_S)
        for _ in range(repeats):
            for v in variants:
                segment(v, args, iterations)
    threshold_us = base.session.late_threshold_fraction / rate * 1e6
    lines = [
        f"Real-time session at {rate:g} Hz (period {1e3 / rate:g} ms), control thread paced by "
        "`MonotonicClock`, stand-in controller (precomputed gravity hold), "
        f"{repeats} x {iterations:,} cycles per variant ({repeats * iterations / rate:g} s), "
        "interleaved, a fresh session per segment. Lateness = SYNC sent minus its deadline; "
        f"late = lateness > {threshold_us:.0f} us (`session.late_threshold_fraction` "
        f"{base.session.late_threshold_fraction:g} of the period). Targets: <= 0.1 % late, "
        "p99 <= 200 us.",
        "",
        "| variant | cycles | late | late [%] | p50 [us] | p99 [us] | max [us] | overruns "
        "| degraded cycles | faults | failed bring-ups |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for v in variants:
        lateness = np.concatenate(v.lateness_s) if v.lateness_s else np.zeros(1)
        p50, p99 = np.percentile(lateness, [50.0, 99.0]) * 1e6
        lines.append(
            f"| {v.name} | {v.cycles:,} | {v.late} | {100.0 * v.late / max(v.cycles, 1):.3f} "
            f"| {p50:.0f} | {p99:.0f} | {v.max_s * 1e6:.0f} | {v.overruns} | {v.degraded} "
            f"| {v.faults} | {v.failed_starts} of {repeats} |"
        )
    lines += ["", machine_line("python-can", "canopen", "numpy", "mujoco")]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.set_defaults(repeats=3)  # 3 x 10,000 cycles = 60 s per variant at 500 Hz
    parser.add_argument(
        "-c", "--config", action="append", default=[], metavar="FILE", help="config layer"
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="config override"
    )
    parser.add_argument("--emulator", choices=("thread", "external"), default="thread")
    parser.add_argument(
        "--spawn-emulator",
        action="store_true",
        help="external: start `berthil emulate --mode realtime` in a subprocess",
    )


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_realtime",
        title="Real-time session deadlines (tools/bench_realtime.py)",
        doc=__doc__,
        run=run,
        default_iterations=10_000,
        argv=argv,
        add_arguments=add_arguments,
        section=section,
    )


def section(args: argparse.Namespace) -> tuple[str, str]:
    """One section per place of the emulator (a thread of this process, or outside)."""
    if args.emulator == "thread":
        return "bench_realtime", "Real-time session deadlines (tools/bench_realtime.py)"
    return (
        "bench_realtime_external",
        "Real-time session deadlines, drives in another process (tools/bench_realtime.py"
        " --emulator external)",
    )


if __name__ == "__main__":
    raise SystemExit(main())
