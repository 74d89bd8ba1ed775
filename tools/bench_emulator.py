"""Benchmark: emulated lock-step cycles per second at a 1 kHz control period, over the bus.

Variants, side by side in one run (each on its own python-can ``virtual`` channel):

* ``drive layer + physics, no bus``: :class:`~berthil.emulator.node.BusNode` fed the
  cycle's frames directly, its answers appended to a list: the emulator's own cost.
* ``emulator alone, thread``: :class:`~berthil.emulator.runner.EmulatedArm` running its
  thread; a bare sender (:class:`~berthil.driver.rawmaster.RawMaster`) sends SYNC,
  waits for the four TPDO1 and sends four RPDO1 per cycle.
* ``emulator alone, pump``: the same, single-threaded: SYNC, ``arm.pump()``, read the
  answers, send the commands (handled by the next pump).

The full cycle with the drive client (the lock-step session) is measured by
``tools/bench_cycle.py``, beside the plant alone.

Every variant runs the same precomputed commands (gravity compensation at the start
pose plus slow sinusoids of a few hundred mA), ``repeats`` times ``iterations``
cycles, interleaved repeat by repeat so that the noise of a shared machine hits them
alike; median and min-max over the repeats.

    python tools/bench_emulator.py               # print the Markdown section
    python tools/bench_emulator.py --write       # also update BENCHMARKS.md
"""

from __future__ import annotations

import gc
import statistics
import time
import uuid
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from benchlib import bench_main, machine_line

from berthil.config import BerthilConfig, load_config
from berthil.driver.rawmaster import RawMaster
from berthil.emulator.node import BusNode
from berthil.emulator.runner import EmulatedArm
from berthil.emulator.simulation import ArmSimulation
from berthil.paths import REPO_ROOT
from berthil.protocol.codec import (
    CONTROL_ENABLE_OPERATION,
    CONTROL_SHUTDOWN,
    CONTROL_SWITCH_ON,
    CycleCodec,
    NmtCommand,
    encode_nmt,
)

RATE_HZ = 1000.0
OVERRIDES = (
    f"bus.control_rate_hz={RATE_HZ:g}",
    "bus.accept_overload=true",  # 1 kHz exceeds the bus-load limit; a virtual bus has none
    "emulator.mode=lockstep",
)
ENABLE = CONTROL_ENABLE_OPERATION  # keeps an enabled drive enabled (enable_all() enables)
ENABLE_SEQUENCE = (CONTROL_SHUTDOWN, CONTROL_SWITCH_ON, CONTROL_ENABLE_OPERATION)
IntArray = npt.NDArray[np.int64]


def make_config() -> BerthilConfig:
    return load_config(overrides=[*OVERRIDES, f"bus.channel=bench{uuid.uuid4().hex[:10]}"])


def make_commands(cfg: BerthilConfig, iterations: int) -> list[list[int]]:
    """Gravity compensation at the start pose plus slow sinusoids [mA], one row per cycle."""
    em = ArmSimulation.from_config(cfg)
    hold_ma = np.array(em.plant.mj_data.qfrc_bias) / em.drives.torque_per_current_n_m_per_ma
    t = np.arange(iterations)[:, None] / RATE_HZ
    wiggle = 300.0 * np.sin(2.0 * np.pi * np.array([0.5, 0.7, 0.3, 0.9]) * t)
    rows: IntArray = np.rint(np.clip(hold_ma + wiggle, -3000, 3000)).astype(np.int64)
    return rows.tolist()  # type: ignore[no-any-return]


class Variant:
    """One way of running cycles; :meth:`run` times ``len(commands)`` of them [s/cycle]."""

    name = ""

    def __init__(self, commands: list[list[int]]) -> None:
        self.commands = commands

    def cycle_fn(self) -> Callable[[list[int]], None]:
        raise NotImplementedError

    def run(self) -> float:
        step = self.cycle_fn()
        commands = self.commands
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

    def close(self) -> None:
        pass


class NoBus(Variant):
    name = "drive layer + physics, no bus"

    def __init__(self, commands: list[list[int]]) -> None:
        super().__init__(commands)
        self.sent: list[tuple[int, bytes]] = []
        arm = EmulatedArm(make_config())
        self.node = BusNode(
            arm.simulation,
            arm.node_ids,
            eds_path=REPO_ROOT / "drivers" / "bert2_drive.eds",
            lockstep=True,
            time_s=lambda: arm.simulation.time_s,
            send=lambda c, d: self.sent.append((c, d)),
        )
        self.node.power_on()
        self.node.handle(0x000, encode_nmt(NmtCommand.START, 0))
        self.codec = CycleCodec(arm.node_ids)
        for control in ENABLE_SEQUENCE:  # the drives apply current only once enabled
            for i, cob_id in enumerate(self.codec.cob_ids_command):
                self.node.handle(cob_id, self.codec.encode_command(i, 0, control))

    def cycle_fn(self) -> Callable[[list[int]], None]:
        handle = self.node.handle
        codec = self.codec
        ids = codec.cob_ids_command
        sent = self.sent

        def step(cmd: list[int]) -> None:
            handle(0x080, b"")
            for i, c in enumerate(cmd):
                handle(ids[i], codec.encode_command(i, c, ENABLE))
            sent.clear()

        return step


class Alone(Variant):
    def __init__(self, commands: list[list[int]], pumped: bool) -> None:
        super().__init__(commands)
        self.pumped = pumped
        self.name = f"emulator alone, {'pump' if pumped else 'thread'}"
        cfg = make_config()
        self.master = RawMaster(channel=str(cfg.bus.channel))
        self.arm = EmulatedArm(cfg)
        if pumped:
            self.arm.open()
        else:
            self.arm.start()
        self.master.nmt(NmtCommand.START)
        self.master.enable_all()  # the drives apply current only once enabled
        if pumped:
            self.arm.pump()
        self.master.wait_for(lambda fs: len(fs) >= 4)  # boot-ups

    def cycle_fn(self) -> Callable[[list[int]], None]:
        master = self.master
        arm = self.arm
        recv = master.bus.recv
        if self.pumped:
            pump = arm.pump

            def step(cmd: list[int]) -> None:
                master.sync()
                pump()
                got = 0
                while got < 4:
                    msg = recv(0.0)
                    if msg is None:
                        raise RuntimeError("pumped emulator did not answer the SYNC")
                    got += 0x181 <= msg.arbitration_id <= 0x184
                master.command_all(cmd, ENABLE)

        else:

            def step(cmd: list[int]) -> None:
                master.sync()
                got = 0
                while got < 4:
                    msg = recv(1.0)
                    if msg is None:
                        raise RuntimeError("emulator thread did not answer the SYNC")
                    got += 0x181 <= msg.arbitration_id <= 0x184
                master.command_all(cmd, ENABLE)

        return step

    def close(self) -> None:
        self.arm.close()
        self.master.close()


def run(iterations: int, repeats: int) -> str:
    """Run every variant ``repeats`` times, interleaved; return the Markdown section body."""
    commands = make_commands(make_config(), iterations)
    variants: list[Variant] = [
        NoBus(commands),
        Alone(commands, pumped=False),
        Alone(commands, pumped=True),
    ]
    samples: dict[str, list[float]] = {v.name: [] for v in variants}
    try:
        for v in variants:  # warm up
            v.run()
        for _ in range(repeats):
            for v in variants:
                samples[v.name].append(1.0 / v.run())
    finally:
        for v in variants:
            v.close()
    lines = [
        f"Lock-step emulated cycles per second at a {1e3 / RATE_HZ:g} ms control period "
        "(4 drives; one cycle = SYNC, physics step, 4 TPDO1 (+ TPDO2 every 50th), 4 RPDO1). "
        "*no bus*: the drive layer and physics fed frames directly; *alone*: a bare sender "
        "(SYNC, wait for the 4 TPDO1, 4 commands) on a python-can `virtual` channel; "
        "*thread*: the emulator's own thread answers; *pump*: `arm.pump()` after the SYNC "
        f"in the caller's thread. {repeats} repeats x {iterations} cycles per variant, "
        "interleaved; median and min-max over the repeats; real-time factor = median "
        "cycles/s x control period. The full cycle with the drive client: "
        "`tools/bench_cycle.py`.",
        "",
        "| variant | median [cycles/s] | min-max [cycles/s] | median [us/cycle] "
        "| real-time factor |",
        "|---|---:|---:|---:|---:|",
    ]
    for v in variants:
        values = samples[v.name]
        median = statistics.median(values)
        lines.append(
            f"| {v.name} | {median:,.0f} | {min(values):,.0f}-{max(values):,.0f} "
            f"| {1e6 / median:.1f} | {median / RATE_HZ:.2f}x |"
        )
    lines += [
        "",
        machine_line("python-can", "canopen", "numpy", "mujoco"),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_emulator",
        title="Emulator on the bus (tools/bench_emulator.py)",
        doc=__doc__,
        run=run,
        default_iterations=2000,
        argv=argv,
    )


if __name__ == "__main__":
    raise SystemExit(main())
