"""Fuzz both ends of a running lock-step bus with 10^6 frames each way (RELIABILITY.md).

Runs :func:`berthil.session.fuzz.fuzz_lockstep` (the same harness as
``tests/test_fuzz_bus.py``, which runs 10^4) twice: random frames (every identifier,
length 0..8, random bytes) and protocol-aware forged ones (valid CRC with wrong counters,
the right counter with other values, genuine frames replayed later, valid TPDO2, stray
SDO responses; valid commands with random counters, SDO requests of every length), each
10^6 into the emulator and 10^6 into the master, spread over the cycles of one run.
Prints a Markdown section with what each end refused and why, the faults the master
latched (and cleared by re-enabling), and the verdicts: no exception, no forged value
fresh, the emulator still answering SYNC and SDO.

    python tools/fuzz_bus.py                   # print the section (several minutes)
    python tools/fuzz_bus.py --write           # also update RELIABILITY.md
    python tools/fuzz_bus.py --frames 100000   # a shorter run
"""

from __future__ import annotations

import argparse
import sys

from benchlib import machine_line, write_section

from berthil.paths import REPO_ROOT
from berthil.session.fuzz import FuzzReport, fuzz_lockstep

OUTPUT = REPO_ROOT / "RELIABILITY.md"
NAME = "fuzz_bus"
TITLE = "Fuzzing the bus (tools/fuzz_bus.py)"


def _reasons(counts: dict[str, int]) -> str:
    shown = [f"{reason} {n:,}" for reason, n in sorted(counts.items()) if n]
    return ", ".join(shown) if shown else "none"


def section(reports: list[FuzzReport], frames: int, cycles: int) -> str:
    lines = [
        f"`berthil.session.fuzz.fuzz_lockstep`: {frames:,} frames into the emulator and"
        f" {frames:,} into the master, spread over {cycles:,} lock-step cycles at the default"
        " 500 Hz (half of the master's between cycles, half while the drives answer a"
        " SYNC); each frame reaches the end whose bus filters take its identifier. A fault"
        " the master latches is cleared with `reenable()` and the run goes on. *Forged*:"
        " valid CRC with wrong counters, the right counter with other values, genuine"
        " frames replayed later, valid TPDO2, stray SDO responses; valid commands with"
        " random counters, SDO requests of every length.",
        "",
        "| | random | forged |" if len(reports) == 2 else "| | run |",
        "|---|---:|---:|" if len(reports) == 2 else "|---|---:|",
    ]

    def row(name: str, values: list[str]) -> None:
        lines.append(f"| {name} | " + " | ".join(values) + " |")

    row("frames to the emulator / of them forged",
        [f"{r.frames_to_emulator:,} / {r.forged_to_emulator:,}" for r in reports])  # fmt: skip
    row("frames to the master / of them forged",
        [f"{r.frames_to_master:,} / {r.forged_to_master:,}" for r in reports])  # fmt: skip
    row("cycles (+ re-enables)", [f"{r.cycles:,} (+{r.reenables:,})" for r in reports])
    row("fresh TPDO1 values checked", [f"{r.fresh_checked:,}" for r in reports])
    row("**fresh values no genuine frame carried**", [f"**{r.forged_fresh}**" for r in reports])
    row("**exceptions**", [f"**{len(r.errors)}**" for r in reports])
    row("**emulator answers SYNC and SDO after**",
        [f"**{'yes' if r.syncs_answered_after and r.sdo_answered_after else 'NO'}**"
         for r in reports])  # fmt: skip
    row("master refused (per reason)", [_reasons(r.master_rejected) for r in reports])
    row("master: valid frames outside a cycle (late, not taken)",
        [f"{r.master_late:,}" for r in reports])  # fmt: skip
    row("drives refused commands (per reason)",
        [_reasons(r.emulator_rejected_commands) for r in reports])  # fmt: skip
    row("drives: malformed frames ignored or aborted (SDO, SYNC, NMT)",
        [f"{r.emulator_malformed:,}" for r in reports])  # fmt: skip
    row("faults the master latched (per reason)", [_reasons(r.faults) for r in reports])
    row("degraded cycles", [f"{r.degraded_cycles:,}" for r in reports])
    row("wall time [s] (frames/s both ways)",
        [f"{r.wall_s:.0f} ({(r.frames_to_emulator + r.frames_to_master) / r.wall_s:,.0f})"
         for r in reports])  # fmt: skip
    for r in reports:
        for error in r.errors:
            lines.append(f"\nError ({'forged' if r.protocol_aware else 'random'}): {error}")
    lines += [
        "",
        "Reading it: every fault above is the master doing its job on a bus someone"
        " writes garbage to (an RPDO1 of the wrong length makes a drive send EMCY 0x8210;"
        " a forged heartbeat saying *stopped* is an NMT-state fault; a forged command a"
        " drive took shows as an applied current the master never commanded); what must"
        " never happen is a forged value taken as fresh, an exception, or a drive that"
        " stops answering.",
        "",
        machine_line("python-can", "canopen", "numpy", "mujoco"),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="frames each way")
    parser.add_argument("--cycles", type=int, default=20_000, help="lock-step cycles")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--write", action="store_true", help=f"update {OUTPUT.name}")
    args = parser.parse_args(argv)
    reports = []
    for protocol_aware in (False, True):
        report = fuzz_lockstep(
            frames_to_emulator=args.frames,
            frames_to_master=args.frames,
            cycles=args.cycles,
            seed=args.seed,
            protocol_aware=protocol_aware,
        )
        print(f"{'forged' if protocol_aware else 'random'}: {report}", file=sys.stderr)
        reports.append(report)
    body = section(reports, args.frames, args.cycles)
    print(body)
    if args.write:
        if not OUTPUT.exists():
            OUTPUT.write_text(
                "# Reliability\n\nWhat berthil's bus path does under attack and faults,"
                " measured by the tools named in each section (the attack list and what"
                ' answers each attack: drivers/README.md, "Attacks and what answers'
                ' them").\n'
            )
        write_section(OUTPUT, NAME, TITLE, body)
    return 0 if all(r.ok for r in reports) else 1


if __name__ == "__main__":
    raise SystemExit(main())
