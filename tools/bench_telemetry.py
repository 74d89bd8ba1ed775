"""Benchmark: what publishing and recording cost the control loop at 1 kHz.

**Synthetic cycle.** A loop paced at 1 kHz by ``MonotonicClock.sleep_until`` runs one
cycle's telemetry calls with realistic inputs: a ``…/control`` sample from numpy arrays
and lists, kept by reference and packed at the flush (``publish_control_later``, as
:class:`~berthil.loop.telemetry.TelemetryObserver` hands them over), the
drives sample from a FeedbackSet and a HealthSnapshot, 13 CAN frames through
``frame_tap``, a truth sample from a GroundTruth. Measured per cycle: the time the loop
spends in the telemetry calls (the cost), and how late the loop woke up against its
deadline.

**Real loop.** The controller loop itself (:class:`~berthil.loop.controller.ControllerLoop`
on a :class:`~berthil.session.LockstepSession`, default experiment, 1 kHz period), paced
to 1 kHz of wall-clock time by a last observer that sleeps to the next deadline, with
``berthil run``'s telemetry (``TelemetryObserver.for_session`` plus the session's frame
tap, Zenoh and the MCAP log in the telemetry process) switched on and off in alternating
blocks of cycles within one run: on this shared machine the load drifts by more than the
effect between separate runs. Measured per cycle: the loop's busy time (from waking to
the end of the cycle: session step with emulator and bus, estimate, law, safety,
observers); the cost of telemetry is the difference of the on and off cycles; the time
inside the observer is shown too.

Synthetic variants, interleaved per repeat:

* *none*: the same loop without telemetry (wake-up baseline);
* *process, default rates*: :class:`~berthil.telemetry.facade.Telemetry` as shipped
  (drives every 20th, truth every 10th cycle), Zenoh and MCAP in the telemetry process;
* *process, all every cycle*: the same with drives and truth every cycle;
* *writer thread*: the design the facade avoids: the same encoded messages handed to a
  thread in the loop's process that writes the MCAP and puts on Zenoh.

Usage: ``python tools/bench_telemetry.py [--iterations N] [--repeats R] [--write]``.
"""

from __future__ import annotations

import math
import os
import queue
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import bench_main, machine_line

from berthil.clock import MonotonicClock
from berthil.config import load_config
from berthil.driver.client import DriverState, FeedbackSet
from berthil.driver.health import HealthMonitor
from berthil.emulator.truth import GroundTruth
from berthil.telemetry.facade import Telemetry
from berthil.telemetry.samples import drives_sample, truth_sample
from berthil.telemetry.schemas import ControlSample, encode

PERIOD_S = 0.001
JOINTS = ["shoulder_flexion", "shoulder_abduction", "humeral_rotation", "elbow_flexion"]
FRAME_IDS = [0x080, 0x181, 0x182, 0x183, 0x184, 0x201, 0x202, 0x203, 0x204, 0x281, 0x282,
             0x283, 0x284]  # fmt: skip


def feedback(cycle: int) -> FeedbackSet:
    z4 = np.zeros(4)
    b4 = np.zeros(4, dtype=bool)
    i4 = np.zeros(4, dtype=np.int64)
    return FeedbackSet(
        cycle=cycle, t_sync_s=0.0, t_s=cycle * PERIOD_S, state=DriverState.ENABLED,
        q_rad=z4 + 0.1, v_rad_s=z4, bridge_counts=i4, applied_current_ma=i4, statusword=i4,
        status=i4, operation_enabled=~b4, drive_fault=b4, current_limit_active=b4,
        watchdog_expired=b4, fresh=~b4, slow_fresh=b4, age_s=z4 + 1e-4, degraded=False,
        faults=(),
    )  # fmt: skip


def truth(t: float) -> GroundTruth:
    z4, z3 = np.zeros(4), np.zeros(3)
    return GroundTruth(
        time_s=t, q_rad=z4, v_rad_per_s=z4, qacc_rad_per_s2=z4, position_ee_in_base=z3,
        velocity_ee_in_base=z3, force_on_hand_in_base_n=z3, payload_mass_kg=0.0,
        motor_torque_n_m=z4, sensor_torque_n_m=z4, applied_current_ma=z4,
        current_limit_active=np.zeros(4, bool), bridge_scale_counts_per_n_m=z4 + 100.0,
        bridge_offset_counts=z4, bridge_faults=("none",) * 4, active_events=(),
    )  # fmt: skip


def control(cycle: int, x: list[float], q: np.ndarray) -> dict[str, Any]:
    """A cycle's control fields as the loop has them: joint state, torques and applied
    currents as numpy arrays (feedback, estimator), Cartesian values and commands as lists
    of floats (controller)."""
    return dict(
        cycle=cycle, t_s=cycle * PERIOD_S, state="running", q_rad=q, v_rad_s=q, x_m=x,
        x_r_m=x, x_d_m=x, f_ext_n=x, tau_measured_n_m=q, tau_gravity_n_m=q,
        current_ma=[1.0, 2.0, 3.0, 4.0], applied_current_ma=np.array([1, 2, 3, 4]),
        current_limit_ma=[3000.0] * 4, saturated=q > 1.0, c=1.0, dz=0.0,
        f_hat_norm=1.0, a_hat_norm=1.0, b_hat_norm=1.0, k_hat_norm=1.0, lateness_s=0.0,
    )  # fmt: skip


def control_json(fields: dict[str, Any]) -> bytes:
    """What the writer-thread design encodes in the loop."""
    return encode(
        ControlSample(**{k: v.tolist() if isinstance(v, np.ndarray) else v
                         for k, v in fields.items()})
    )  # fmt: skip


class ThreadWriter:
    """The rejected design: one writer thread in the loop's process (MCAP + Zenoh)."""

    def __init__(self, cfg: Any, path: Path) -> None:
        from berthil.log.writer import SessionWriter
        from berthil.telemetry.keys import KeySpace
        from berthil.telemetry.zsession import controller_config, open_session

        self.keys = KeySpace(cfg.telemetry.robot)
        self.writer = SessionWriter(
            path, self.keys, cfg.log, epoch_ns=0, t0_s=0.0, channel="b", joint_names=JOINTS
        )
        self.session = open_session(controller_config(cfg.telemetry.zenoh), "bench")
        self.pubs = {k: self.session.declare_publisher(k) for k in self.keys.published()}
        self.q: queue.SimpleQueue[tuple[str, float, bytes] | None] = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (item := self.q.get()) is not None:
            topic, t, payload = item
            if topic == self.keys.can:
                self.writer.write_frame_payload(t, payload)
            else:
                self.writer.write(topic, t, payload)
                self.pubs[topic].put(payload)
            self.writer.maybe_flush()

    def close(self) -> None:
        self.q.put(None)
        self.thread.join()
        self.writer.close()
        self.session.close()


_A = np.eye(6) + 0.01
_B = np.ones(6)


def controller_work() -> None:
    """Stand-in for the cycle's control computations before telemetry (not timed): ~60
    small numpy operations, so the telemetry calls do not run on a cold interpreter."""
    v = _B
    for _ in range(20):
        v = _A @ v
        v = v / np.linalg.norm(v)
        v = np.clip(v, -1.0, 1.0)


def run_loop(cycles: int, step: Callable[[int], None] | None) -> tuple[list[float], list[float]]:
    """Per-cycle telemetry cost and wake-up lateness [s] of a 1 kHz loop."""
    clock = MonotonicClock()
    cost, late = [], []
    t_next = clock.now_s() + PERIOD_S
    for k in range(cycles):
        clock.sleep_until(t_next)
        late.append(clock.now_s() - t_next)
        controller_work()
        t0 = clock.now_s()
        if step is not None:
            step(k)
            cost.append(clock.now_s() - t0)
        t_next += PERIOD_S
    return cost, late


def variants(tmp: Path) -> dict[str, Callable[[int], tuple[list[float], list[float]]]]:
    x, q = [0.3, 0.1, -0.2], np.array([0.05, 0.78, 0.03, -0.76])
    health = HealthMonitor([1, 2, 3, 4])
    frame = b"\x01\x02\x03\x04\x05\x06\x07\x08"

    def process(every_cycle: bool) -> Callable[[int], tuple[list[float], list[float]]]:
        def go(cycles: int) -> tuple[list[float], list[float]]:
            rates = (
                ["telemetry.drives_every_n_cycles=1", "telemetry.truth_every_n_cycles=1"]
                if every_cycle
                else []
            )
            cfg = load_config(
                overrides=[
                    f"telemetry.zenoh.listen=[tcp/127.0.0.1:{17800 + (uuid.uuid4().int % 150)}]",
                    *rates,
                ]
            )
            tel = Telemetry.from_config(
                cfg, joint_names=JOINTS, log_path=tmp / f"{uuid.uuid4().hex}.mcap"
            )

            fbs = [feedback(k) for k in range(cycles)]  # the session's, not telemetry's cost
            fields = [control(k, x, q) for k in range(cycles)]  # the loop has them at hand
            tel.set_control_source(lambda d: tuple(d.values()))  # in publish_control's order

            def step(k: int) -> None:
                t = k * PERIOD_S
                for fid in FRAME_IDS:
                    tel.frame_tap(t, fid, frame, fid > 0x180)
                tel.publish_drives(fbs[k], lambda: health.snapshot(t))
                tel.publish_truth(k, t, lambda: truth(t))
                tel.publish_control_later(fields[k])

            try:
                return run_loop(cycles, step)
            finally:
                tel.close()

        return go

    def thread(cycles: int) -> tuple[list[float], list[float]]:
        cfg = load_config(
            overrides=[f"telemetry.zenoh.listen=[tcp/127.0.0.1:{17950 + uuid.uuid4().int % 40}]"]
        )
        w = ThreadWriter(cfg, tmp / f"{uuid.uuid4().hex}.mcap")
        keys = w.keys
        fbs = [feedback(k) for k in range(cycles)]
        fields = [control(k, x, q) for k in range(cycles)]

        def step(k: int) -> None:
            t = k * PERIOD_S
            for fid in FRAME_IDS:
                p = w.writer.frame_payload(t, fid, frame, fid > 0x180)
                w.q.put((keys.can, t, p))
            w.q.put((keys.drives, t, encode(drives_sample(fbs[k], health.snapshot(t), JOINTS))))
            w.q.put((keys.truth, t, encode(truth_sample(k, t, truth(t)))))
            w.q.put((keys.control, t, control_json(fields[k])))

        try:
            return run_loop(cycles, step)
        finally:
            w.close()

    def baseline(cycles: int) -> tuple[list[float], list[float]]:
        return run_loop(cycles, None)

    return {
        "none (wake-up baseline)": baseline,
        "process, default rates": process(False),
        "process, all every cycle": process(True),
        "writer thread in the loop's process": thread,
    }


def us(values: list[float], p: float) -> float:
    return float(np.percentile(values, p)) * 1e6 if values else float("nan")


# --------------------------------------------------------------------------- the real loop

WARM_UP_CYCLES = 200


class _Pacer:
    """Last observer: sleeps to the next 1 kHz deadline; records each cycle's busy time
    (from waking to this call) and how late it woke."""

    def __init__(self) -> None:
        self.clock = MonotonicClock()
        self.t_next = 0.0
        self.t_wake = 0.0
        self.busy: list[float] = []
        self.late: list[float] = []

    def on_cycle(self, loop: object, fb: object, current_ma: object) -> None:
        now = self.clock.now_s()
        if self.t_next:
            self.busy.append(now - self.t_wake)
        else:
            self.t_next = now
        self.t_next += PERIOD_S
        self.clock.sleep_until(self.t_next)
        self.t_wake = self.clock.now_s()
        self.late.append(self.t_wake - self.t_next)

    def on_state(self, *args: object) -> None:
        pass


class _Switched:
    """Telemetry switched on and off in alternating blocks of cycles within one run: the
    observer and the frame tap act only while ``on``; records which cycles were on."""

    def __init__(self, observer: Any, tap: Any, block: int) -> None:
        self.observer = observer
        self.tap = tap
        self.block = block
        self.on = False
        self.n = 0
        self.on_cycles: list[bool] = []
        self.spent: list[float] = []
        self.tap_s = 0.0
        """Time in the frame tap while on [s] (with the timer's own ~0.1 µs per call)."""

    def frame_tap(self, t_s: float, cob_id: int, data: bytes, is_rx: bool) -> None:
        if self.on:
            t0 = time.perf_counter()
            self.tap(t_s, cob_id, data, is_rx)
            self.tap_s += time.perf_counter() - t0

    def on_cycle(self, loop: object, fb: object, current_ma: object) -> None:
        self.on_cycles.append(self.on)
        if self.on:
            t0 = time.perf_counter()
            self.observer.on_cycle(loop, fb, current_ma)
            self.spent.append(time.perf_counter() - t0)
        self.n += 1
        self.on = (self.n // self.block) % 2 == 1

    def on_state(self, *args: Any) -> None:
        self.observer.on_state(*args)


def process_cpu_s(pid: int | None) -> float:
    """CPU time (user + system, all threads) of process ``pid`` so far [s] (Linux
    ``/proc``; NaN without it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, TypeError):
        return math.nan
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def real_loop(cycles: int, block: int, tmp: Path) -> dict[str, list[float]]:
    """The controller loop paced at 1 kHz, telemetry on and off in alternating blocks of
    ``block`` cycles (see the module docstring)."""
    import sys

    from berthil.loop.controller import ControllerLoop
    from berthil.loop.telemetry import TelemetryObserver
    from berthil.model import ArmModel
    from berthil.paths import REPO_ROOT
    from berthil.session import LockstepSession

    sys.path.insert(0, str(REPO_ROOT / "tests"))
    from loop_helpers import truth_estimator

    port = 17700 + uuid.uuid4().int % 90
    cfg = load_config(
        overrides=[
            "bus.control_rate_hz=1000",
            "bus.accept_overload=true",
            f"telemetry.zenoh.listen=[tcp/127.0.0.1:{port}]",
            f"log.folder={tmp}",
        ]
    )
    model = ArmModel.from_mjcf()
    with LockstepSession.from_config(cfg) as session:
        pacer = _Pacer()
        tel = Telemetry.from_config(cfg, clock=session.clock, joint_names=model.joint_names)
        switched = _Switched(TelemetryObserver.for_session(tel, session), tel.frame_tap, block)
        session.add_frame_tap(switched.frame_tap)
        loop = ControllerLoop(
            session, model, cfg, truth_estimator(cfg, session, model),
            observers=[switched, pacer],
        )  # fmt: skip
        pid = tel._proc.pid if tel._proc is not None else None
        cpu0, wall0 = process_cpu_s(pid), time.monotonic()
        try:
            loop.run((cycles + WARM_UP_CYCLES) * session.period_s)
            agent_cpu = (process_cpu_s(pid) - cpu0) / (time.monotonic() - wall0)
        finally:
            tel.close()
    settle = block // 5  # the first cycles of a block still see the other's after-effects
    busy = {True: [], False: []}  # type: dict[bool, list[float]]
    # busy[i] is cycle i+1's (from waking after cycle i to cycle i+1's end)
    for i, b in enumerate(pacer.busy[WARM_UP_CYCLES:cycles], start=WARM_UP_CYCLES + 1):
        if i % block >= settle and i < len(switched.on_cycles):
            busy[switched.on_cycles[i]].append(b)
    return {
        "on": busy[True],
        "off": busy[False],
        "observer": switched.spent,
        "tap_per_cycle": [switched.tap_s / max(1, len(switched.spent))],
        "dropped": [float(tel.stats.dropped_records)],
        "agent_cpu": [agent_cpu],
    }


def run_real_loop(cycles: int, repeats: int, block: int = 100) -> str:
    on: list[float] = []
    off: list[float] = []
    observer: list[float] = []
    taps: list[float] = []
    agent_cpu: list[float] = []
    dropped = 0
    diffs = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            r = real_loop(cycles, block, Path(d))
            on += r["on"]
            off += r["off"]
            observer += r["observer"]
            taps += r["tap_per_cycle"]
            agent_cpu += r["agent_cpu"]
            dropped += int(sum(r["dropped"]))
            diffs.append(us(r["on"], 50) - us(r["off"], 50))
    rows = [
        "| cycles | busy median [us/cycle] | busy mean [us] | busy p99 [us] |",
        "|---|---:|---:|---:|",
    ]
    for name, x in (("telemetry off", off), ("telemetry on", on)):
        rows.append(
            f"| {name} | {us(x, 50):.1f} | {float(np.mean(x)) * 1e6:.1f} | {us(x, 99):.1f} |"
        )
    cost_med = us(on, 50) - us(off, 50)
    cost_mean = (float(np.mean(on)) - float(np.mean(off))) * 1e6
    return (
        "The real loop: `ControllerLoop` on `LockstepSession` (default experiment, 1 kHz period,"
        " emulator and bus in the same thread) paced to 1 kHz of wall-clock time, with the"
        " telemetry of `berthil run` (`TelemetryObserver.for_session` + the frame tap; Zenoh"
        " on, MCAP log on, default rates) switched on and off in alternating blocks of"
        f" {block} cycles within each run (the first {block // 5} cycles of a block left out),"
        " so that both see the same machine; *busy* = from waking to the end of the cycle."
        f" {repeats} runs x {cycles} cycles.\n\n"
        + "\n".join(rows)
        + f"\n\nCost of telemetry in the real loop: **{cost_med:.1f} us per cycle on median**"
        f" (busy median on - off; per run {', '.join(f'{x:.1f}' for x in diffs)}),"
        f" {cost_mean:.1f} us on mean; inside the observer alone: median {us(observer, 50):.1f}"
        f" us, mean {float(np.mean(observer)) * 1e6:.1f} us, p99 {us(observer, 99):.1f} us; in"
        f" the frame tap (inside the session step, ~13 frames per cycle, timed per call):"
        f" {float(np.mean(taps)) * 1e6:.1f} us per cycle. The telemetry process (Zenoh, MCAP;"
        " its CPU time over the run's wall time, all its threads, telemetry on half the"
        f" time): {100 * float(np.mean(agent_cpu)):.1f} % of a core"
        f" ({', '.join(f'{100 * x:.1f}' for x in agent_cpu)} per run)."
        f" Records dropped: {dropped}. Budget"
        " (issue 11): 30 us median.\n"
    )


def realtime_late(seconds: float, telemetry: bool, tmp: Path) -> tuple[int, int, float]:
    """``berthil run``'s loop in real time (500 Hz, emulator thread), with or without
    telemetry: (late cycles, cycles, lateness p99 [s])."""
    import sys

    from berthil.loop.controller import ControllerLoop
    from berthil.loop.telemetry import TelemetryObserver
    from berthil.model import ArmModel
    from berthil.paths import REPO_ROOT
    from berthil.session import LockstepSession, RealtimeSession

    sys.path.insert(0, str(REPO_ROOT / "tests"))
    from loop_helpers import truth_estimator

    cfg = load_config(
        overrides=[
            f"telemetry.zenoh.listen=[tcp/127.0.0.1:{17790 + uuid.uuid4().int % 90}]",
            f"log.folder={tmp}",
        ]
    )
    model = ArmModel.from_mjcf()
    with LockstepSession.from_config(cfg) as lockstep:  # the stand-in calibration's truth
        force = truth_estimator(cfg, lockstep, model)
    with RealtimeSession.from_config(cfg, emulator="thread") as session:
        observers: list[Any] = []
        tel = None
        if telemetry:
            tel = Telemetry.from_config(cfg, clock=session.clock, joint_names=model.joint_names)
            session.add_frame_tap(tel.frame_tap)
            observers.append(TelemetryObserver.for_session(tel, session))
        try:
            ControllerLoop(session, model, cfg, force, observers=observers).run(seconds)
        finally:
            if tel is not None:
                tel.close()
        stats = session.deadline_stats()
    return stats.late_cycles, stats.cycles, stats.lateness_p99_s


def run_realtime(seconds: float, repeats: int) -> str:
    got: dict[bool, list[tuple[int, int, float]]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            for with_tel in (False, True):
                got[with_tel].append(realtime_late(seconds, with_tel, Path(d)))
    rows = [
        "| loop | late cycles (all repeats) | late per repeat | lateness p99 per repeat [ms] |",
        "|---|---:|---|---|",
    ]
    for name, with_tel in (("without telemetry", False), ("with telemetry", True)):
        r = got[with_tel]
        late, cycles = sum(x[0] for x in r), sum(x[1] for x in r)
        rows.append(
            f"| {name} | {late} of {cycles} ({100 * late / cycles:.2f} %) |"
            f" {', '.join(str(x[0]) for x in r)} | {', '.join(f'{x[2] * 1e3:.2f}' for x in r)} |"
        )
    return (
        f"Real time: the same loop on a `RealtimeSession` (500 Hz, emulator thread), {repeats}"
        f" repeats x {seconds:g} s per variant, interleaved; late = SYNC more than 0.5 ms after"
        " its deadline (the session's deadline monitor).\n\n" + "\n".join(rows) + "\n"
    )


def run(iterations: int, repeats: int, args: Any) -> str:
    synthetic = run_synthetic(iterations, repeats)
    loop = run_real_loop(args.loop_cycles, args.loop_repeats) if args.loop_cycles else ""
    if args.realtime_s > 0:
        loop += "\n" + run_realtime(args.realtime_s, args.loop_repeats)
    return (
        synthetic
        + ("\n" + loop if loop else "")
        + "\n"
        + machine_line("eclipse-zenoh", "mcap", "msgspec", "numpy", "mujoco")
        + "\n"
    )


def run_synthetic(iterations: int, repeats: int) -> str:
    with tempfile.TemporaryDirectory() as d:
        vs = variants(Path(d))
        cost: dict[str, list[float]] = {k: [] for k in vs}
        late: dict[str, list[float]] = {k: [] for k in vs}
        medians: dict[str, list[float]] = {k: [] for k in vs}
        for _ in range(repeats):
            for name, go in vs.items():
                c, lt = go(iterations)
                cost[name] += c
                late[name] += lt
                if c:
                    medians[name].append(us(c, 50))
                time.sleep(0.2)
    rows = [
        "| variant | cost median [us/cycle] | cost mean [us] | cost p99 [us] |"
        " median of repeats min-max [us] | wake-up late median [us] | wake-up late p99 [us] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in vs:
        m = medians[name]
        spread = f"{min(m):.1f}-{max(m):.1f}" if m else "-"
        c = cost[name]
        rows.append(
            f"| {name} | {us(c, 50):.1f} | {float(np.mean(c)) * 1e6:.1f} | {us(c, 99):.1f} |"
            f" {spread} | {us(late[name], 50):.1f} | {us(late[name], 99):.1f} |"
            if c
            else f"| {name} | - | - | - | - | {us(late[name], 50):.1f} | {us(late[name], 99):.1f} |"
        )
    doc = (
        "Synthetic cycle: a 1 kHz loop (MonotonicClock.sleep_until) runs one realistic cycle of"
        " telemetry calls: a control sample from numpy arrays and lists (as the loop has them;"
        " kept by reference, packed in the cycles that add a drives or truth sample and at the"
        " flush),"
        " 13 CAN frames through `frame_tap`, the drives sample (FeedbackSet + HealthSnapshot)"
        " and a truth sample (at the configured rates, or every cycle). *cost* = time in the"
        " telemetry calls per cycle; *wake-up late* = how late the loop woke against its"
        " deadline. Before the telemetry calls each cycle does ~60 small numpy operations"
        f" (untimed) as a stand-in for the control computations. {repeats} repeats x"
        f" {iterations} cycles per variant, interleaved; percentiles over all cycles, spread ="
        " min-max of the per-repeat medians."
    )
    return doc + "\n\n" + "\n".join(rows) + "\n"


def _arguments(parser: Any) -> None:
    parser.add_argument(
        "--loop-cycles", type=int, default=3000, help="real loop: cycles per repeat (0: skip)"
    )
    parser.add_argument("--loop-repeats", type=int, default=5, help="real loop: repeats")
    parser.add_argument(
        "--realtime-s", type=float, default=0.0, help="also real time: seconds per repeat"
    )


if __name__ == "__main__":
    raise SystemExit(
        bench_main(
            name="bench_telemetry",
            title="Telemetry and recording on the control loop (tools/bench_telemetry.py)",
            doc=__doc__,
            run=run,
            default_iterations=2000,
            add_arguments=_arguments,
        )
    )
