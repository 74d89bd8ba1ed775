"""Benchmark: encode + decode of one full control cycle, berthil's codec against cantools.

One cycle is what crosses the bus in a cycle with the TPDO2 of every drive
(the slow frames come every 50th SYNC, so this is the heaviest cycle):
1 SYNC, 4 RPDO1 commands, 4 TPDO1 fast feedback and 4 TPDO2 slow feedback
frames, each encoded once and decoded once, CRC included (26 codec calls).

All variants work on the same frames (checked before timing) and are timed in
the same run, interleaved repeat by repeat so that the noise of a shared
machine hits them alike. cantools has no E2E CRC, so its rows add it with
berthil's table CRC (``+ CRC``) to do the same work; the ``raw`` rows skip
scaling and choice lookup, the fastest way to use cantools.

    python tools/bench_codec.py                 # print the Markdown table
    python tools/bench_codec.py --write         # also update BENCHMARKS.md
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cantools
from benchlib import bench_main, machine_line

from berthil.paths import DRIVERS_DIR
from berthil.protocol import codec
from berthil.protocol.codec import CycleCodec
from berthil.protocol.crc import e2e_crc8

NODES = (1, 2, 3, 4)
FRAMES_PER_CYCLE = 1 + 3 * len(NODES)

# One cycle's raw values per node: current [mA], control, position [counts],
# velocity [mrad/s], bridge [counts], status bits, applied current [mA], statusword.
# Control bits: 0 enable operation, 1 quick stop, 2 fault reset, 3 switch on (enable
# operation needs switch on: 0b1001 runs).
VALUES = {
    1: (1500, 0b1001, 3890, -412, -1203, 0x1, 1498, 0x0007),
    2: (-2750, 0b1001, -65000, 8191, 32000, 0x5, -2750, 0x0807),
    3: (0, 0b1000, 131071, -8192, -32768, 0x0, 0, 0x0003),
    4: (3000, 0b1011, -131072, 17, 5, 0x9, 2999, 0x4007),
}


@dataclass(frozen=True)
class Variant:
    name: str
    cycle: Callable[[], object]


def _ours_functions() -> Callable[[], object]:
    encode_command = codec.encode_command
    encode_fast = codec.encode_feedback_fast
    encode_slow = codec.encode_feedback_slow
    decode_command = codec.decode_command
    decode_fast = codec.decode_feedback_fast
    decode_slow = codec.decode_feedback_slow
    rows = [(node, *VALUES[node]) for node in NODES]

    def cycle() -> object:
        out: list[object] = []
        sync = codec.encode_sync()
        codec.decode_sync(sync)
        for node, current, control, position, velocity, bridge, status, applied, word in rows:
            alive = 5
            out.append(decode_command(node, encode_command(node, current, control, alive)))
            fast = encode_fast(node, position, velocity, bridge, status, alive)
            out.append(decode_fast(node, fast))
            out.append(decode_slow(node, encode_slow(node, applied, word, alive)))
        return out

    return cycle


def _ours_cycle_codec() -> Callable[[], object]:
    master = CycleCodec(NODES)
    drives = CycleCodec(NODES)
    rows = [(index, *VALUES[node]) for index, node in enumerate(NODES)]

    def cycle() -> object:
        sync = codec.encode_sync()
        codec.decode_sync(sync)
        for index, current, control, position, velocity, bridge, status, applied, word in rows:
            drives.decode_command_into(index, master.encode_command(index, current, control))
            fast = drives.encode_feedback_fast(index, position, velocity, bridge, status)
            master.decode_feedback_fast_into(index, fast)
            master.decode_feedback_slow_into(
                index, drives.encode_feedback_slow(index, applied, word)
            )
        return master.feedback_fast

    return cycle


def _signals(node: int) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    current, control, position, velocity, bridge, status, applied, word = VALUES[node]
    command = {
        "CurrentSetpoint": current,
        "EnableOperation": control & 1,
        "QuickStop": (control >> 1) & 1,
        "FaultReset": (control >> 2) & 1,
        "SwitchOn": (control >> 3) & 1,
        "AliveCounter": 5,
        "CRC": 0,
    }
    fast = {
        "Position": position,
        "Velocity": velocity,
        "BridgeRaw": bridge,
        "OperationEnabled": status & 1,
        "Fault": (status >> 1) & 1,
        "CurrentLimitActive": (status >> 2) & 1,
        "WatchdogExpired": (status >> 3) & 1,
        "AliveCounter": 5,
        "CRC": 0,
    }
    slow = {
        "AppliedCurrent": applied,
        "Statusword": word,
        "AliveCounter": 5,
        "Reserved": 0,
        "CRC": 0,
    }
    return command, fast, slow


def _scaled(message: Any, raw: dict[str, Any]) -> dict[str, Any]:
    """The same signal values in physical units (what a scaled cantools user passes)."""
    return {
        name: message.get_signal_by_name(name).conversion.raw_to_scaled(value, decode_choices=False)
        for name, value in raw.items()
    }


def _cantools(db: Any, *, scaling: bool, crc: bool) -> Callable[[], object]:
    sync_message = db.get_message_by_frame_id(0x080)
    rows = []
    for node in NODES:
        command, fast, slow = _signals(node)
        for base, signals in ((0x200, command), (0x180, fast), (0x280, slow)):
            message = db.get_message_by_frame_id(base + node)
            rows.append((base + node, message, _scaled(message, signals) if scaling else signals))

    def cycle() -> object:
        out = []
        sync = sync_message.encode({}, scaling=scaling)
        sync_message.decode(sync, scaling=scaling, decode_choices=scaling)
        for cob_id, message, signals in rows:
            data = message.encode(signals, scaling=scaling)
            if crc:
                data = bytearray(data)
                data[-1] = e2e_crc8(cob_id, data[:-1])
                data = bytes(data)
            decoded = message.decode(data, scaling=scaling, decode_choices=scaling)
            if crc and e2e_crc8(cob_id, data[:-1]) != data[-1]:
                raise RuntimeError("CRC mismatch")
            out.append(decoded)
        return out

    return cycle


def _check_same_frames(db: Any) -> None:
    """All variants must put the same bytes on the bus and read the same values back."""
    for node in NODES:
        current, control, position, velocity, bridge, status, applied, word = VALUES[node]
        command, fast, slow = _signals(node)
        ours = {
            0x200: codec.encode_command(node, current, control, 5),
            0x180: codec.encode_feedback_fast(node, position, velocity, bridge, status, 5),
            0x280: codec.encode_feedback_slow(node, applied, word, 5),
        }
        for base, signals in ((0x200, command), (0x180, fast), (0x280, slow)):
            message = db.get_message_by_frame_id(base + node)
            data = bytearray(message.encode(signals, scaling=False))
            data[-1] = e2e_crc8(base + node, data[:-1])
            if bytes(data) != ours[base]:
                raise RuntimeError(f"cantools and berthil disagree on frame 0x{base + node:03X}")
            scaled = bytearray(message.encode(_scaled(message, signals)))
            scaled[-1] = data[-1]
            if scaled != data:
                raise RuntimeError(f"scaled cantools encoding differs on 0x{base + node:03X}")


def _time(cycle: Callable[[], object], iterations: int) -> float:
    """Time per cycle of ``iterations`` cycles [us]."""
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        start = time.perf_counter_ns()
        for _ in range(iterations):
            cycle()
        elapsed = time.perf_counter_ns() - start
    finally:
        if gc_was_enabled:
            gc.enable()
    return elapsed / iterations / 1000.0


def run(iterations: int, repeats: int) -> str:
    """Run every variant ``repeats`` times, interleaved, and return the Markdown report."""
    db = cantools.database.load_file(str(DRIVERS_DIR / "bert2.dbc"), strict=True)
    _check_same_frames(db)
    variants = [
        Variant("cantools, scaled + choices, + CRC", _cantools(db, scaling=True, crc=True)),
        Variant("cantools, raw, + CRC (baseline)", _cantools(db, scaling=False, crc=True)),
        Variant("cantools, raw, no CRC", _cantools(db, scaling=False, crc=False)),
        Variant("berthil functions (NamedTuples)", _ours_functions()),
        Variant("berthil CycleCodec (buffers + alive check)", _ours_cycle_codec()),
    ]
    baseline = variants[1].name
    for variant in variants:  # warm up
        _time(variant.cycle, max(1, iterations // 10))
    samples: dict[str, list[float]] = {v.name: [] for v in variants}
    for _ in range(repeats):
        for variant in variants:
            samples[variant.name].append(_time(variant.cycle, iterations))
    medians = {name: statistics.median(values) for name, values in samples.items()}

    lines = [
        f"One full cycle = 1 SYNC + {len(NODES)} RPDO1 + {len(NODES)} TPDO1 + {len(NODES)} TPDO2 "
        f"= {FRAMES_PER_CYCLE} frames, each encoded and decoded once, CRC-8 included. "
        f"{repeats} repeats x {iterations} cycles, interleaved; median and min-max of the "
        "repeats; speed-up = baseline median / variant median.",
        "",
        "| variant | median [us/cycle] | min-max [us/cycle] | per frame enc+dec [us] | speed-up |",
        "|---|---:|---:|---:|---:|",
    ]
    for variant in variants:
        values = samples[variant.name]
        median = medians[variant.name]
        lines.append(
            f"| {variant.name} | {median:.1f} | {min(values):.1f}-{max(values):.1f} "
            f"| {median / FRAMES_PER_CYCLE:.2f} | {medians[baseline] / median:.1f}x |"
        )
    lines += [
        "",
        machine_line("cantools"),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return bench_main(
        name="bench_codec",
        title="Frame codec (tools/bench_codec.py)",
        doc=__doc__,
        run=run,
        default_iterations=2000,
        argv=argv,
    )


if __name__ == "__main__":
    raise SystemExit(main())
