"""Benchmark: what publishing and recording cost the control loop at 1 kHz.

A loop paced at 1 kHz by ``MonotonicClock.sleep_until`` runs a realistic synthetic
cycle's telemetry: one ``…/control`` sample built from numpy arrays, the drives sample
from a FeedbackSet and a HealthSnapshot, 13 CAN frames through ``frame_tap``, a truth
sample from a GroundTruth. Measured per cycle: the time the loop spends in the
telemetry calls (the cost), and how late the loop woke up against its deadline.

Variants, interleaved per repeat:

* *none*: the same loop without telemetry (wake-up baseline);
* *process, default rates*: :class:`~berthil.telemetry.facade.Telemetry` as shipped
  (drives every 10th, truth every 5th cycle), Zenoh and MCAP in the telemetry process;
* *process, all every cycle*: the same with drives and truth every cycle;
* *writer thread*: the design the facade avoids: the same encoded messages handed to a
  thread in the loop's process that writes the MCAP and puts on Zenoh.

Usage: ``python tools/bench_telemetry.py [--iterations N] [--repeats R] [--write]``.
"""

from __future__ import annotations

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
from berthil.telemetry.samples import control_sample, drives_sample, truth_sample
from berthil.telemetry.schemas import encode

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


def control(cycle: int, x: np.ndarray, q: np.ndarray) -> Any:
    return control_sample(
        cycle=cycle, t_s=cycle * PERIOD_S, state="tracking", q_rad=q, v_rad_s=q, x_m=x,
        x_r_m=x, x_d_m=x, f_ext_n=x, tau_measured_n_m=q, tau_gravity_n_m=q, current_ma=q,
        applied_current_ma=q, current_limit_ma=q + 3000.0, saturated=q > 1.0, c=1.0, dz=0.0,
        f_hat_norm=1.0, a_hat_norm=1.0, b_hat_norm=1.0, k_hat_norm=1.0, lateness_s=0.0,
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
    x, q = np.array([0.3, 0.1, -0.2]), np.array([0.05, 0.78, 0.03, -0.76])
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

            def step(k: int) -> None:
                t = k * PERIOD_S
                for fid in FRAME_IDS:
                    tel.frame_tap(t, fid, frame, fid > 0x180)
                tel.publish_drives(fbs[k], lambda: health.snapshot(t))
                tel.publish_truth(k, t, lambda: truth(t))
                tel.publish_control(control(k, x, q))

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

        def step(k: int) -> None:
            t = k * PERIOD_S
            for fid in FRAME_IDS:
                p = w.writer.frame_payload(t, fid, frame, fid > 0x180)
                w.q.put((keys.can, t, p))
            w.q.put((keys.drives, t, encode(drives_sample(fbs[k], health.snapshot(t), JOINTS))))
            w.q.put((keys.truth, t, encode(truth_sample(k, t, truth(t)))))
            w.q.put((keys.control, t, encode(control(k, x, q))))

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


def run(iterations: int, repeats: int) -> str:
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
        "| variant | cost median [us/cycle] | cost p99 [us] | median of repeats min-max [us] |"
        " wake-up late median [us] | wake-up late p99 [us] |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name in vs:
        m = medians[name]
        spread = f"{min(m):.1f}-{max(m):.1f}" if m else "-"
        c = cost[name]
        rows.append(
            f"| {name} | {us(c, 50):.1f} | {us(c, 99):.1f} | {spread} |"
            f" {us(late[name], 50):.1f} | {us(late[name], 99):.1f} |"
            if c
            else f"| {name} | - | - | - | {us(late[name], 50):.1f} | {us(late[name], 99):.1f} |"
        )
    doc = (
        "A 1 kHz loop (MonotonicClock.sleep_until) runs one realistic cycle of telemetry calls:"
        " a control sample built from numpy arrays, 13 CAN frames through `frame_tap`, the drives"
        " sample (FeedbackSet + HealthSnapshot) and a truth sample (at the configured rates, or"
        " every cycle). *cost* = time in the telemetry calls per cycle; *wake-up late* = how late"
        " the loop woke against its deadline. Before the telemetry calls each cycle does ~60"
        " small numpy operations (untimed) as a stand-in for the control computations. "
        f"{repeats} repeats x {iterations} cycles per variant, interleaved; percentiles over all"
        " cycles, spread = min-max of the per-repeat medians. Budget (issue 11): 30 us median."
    )
    return (
        doc
        + "\n\n"
        + "\n".join(rows)
        + "\n\n"
        + machine_line("eclipse-zenoh", "mcap", "msgspec", "numpy")
        + "\n"
    )


if __name__ == "__main__":
    raise SystemExit(
        bench_main(
            name="bench_telemetry",
            title="Telemetry and recording on the control loop (tools/bench_telemetry.py)",
            doc=__doc__,
            run=run,
            default_iterations=2000,
        )
    )
