"""Benchmark: a CAN bus between two processes on one machine, at the 500 Hz and 1 kHz cycle.

A master (this process) and a responder (a subprocess standing in for the emulated
arm) run the bus traffic of the control cycle: per cycle the master sends SYNC,
the responder answers with 4 TPDO1 (8 bytes; 4 TPDO2 of 6 bytes every 50th SYNC),
the master waits for the 4 TPDO1 (at most 0.8 of the period) and sends 4 RPDO1
(4 bytes), paced by a monotonic deadline. Every frame carries its cycle index, so
each end counts what it lost and when each frame arrived. Bridges, side by side:

* ``python-can-remote``: the responder hosts ``can_remote.RemoteServer`` (a websocket
  server bridging a python-can ``virtual`` channel, bound to 127.0.0.1) and sits on
  that channel; the master is ``can.Bus(interface="remote")``.
* ``berthil-tcp``: the responder hosts a :class:`~berthil.bus.tcp_hub.TcpHub` and is
  attached to it in-process (what ``berthil emulate`` does); the master is a
  ``can.Bus(interface="berthil-tcp")`` over TCP.
* ``berthil-tcp, own socket``: the same, the responder's bus a TCP connection to the
  hub in its own process (``attach_in_process=False``): what the in-process attach saves.
* ``berthil-tcp, batched sends``: as ``berthil-tcp``, but each end puts its frames of a
  cycle on the bus in one write (``TcpBus.send_batch``): what the emulator and the
  drive client would gain from using it.
* ``berthil-tcp, hub process``: the hub alone in a third process (``berthil bus
  serve``), master and responder both connect to it.
* ``virtual, one process`` (reference): python-can's ``virtual`` bus, the responder in
  a thread of the master's process: what ``berthil emulate`` cannot offer to another
  process.

Figures: frames lost (sent but never received, both directions, after a 1 s drain),
cycles whose 4 TPDO1 were not in within 0.8 of the period, one-way latency (send
call to ``recv`` returning, both ends on ``CLOCK_MONOTONIC``) of SYNC (master to
responder) and of the first TPDO1 (responder to master), the cycle round trip (SYNC
sent to the 4th TPDO1 received), CPU time of all processes of the run (user + system,
``/proc``) per frame carried, benchmark logic included (the same for every bridge).
Then a burst of 10,000 frames sent back to back, master to responder: how many
arrived, and at what rate. ``iterations`` cycles per run (after 200 warm-up
cycles), ``repeats`` runs per bridge and rate, interleaved; percentiles over all
cycles of all runs.

    python tools/bench_xproc.py --iterations 10000 --repeats 2         # print the section
    python tools/bench_xproc.py --iterations 30000 --repeats 2 --write # and update BENCHMARKS.md
"""

from __future__ import annotations

import json
import math
import os
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
from benchlib import bench_main, machine_line

from berthil.bus.tcp import TcpBus
from berthil.bus.tcp_hub import TcpHub
from berthil.paths import REPO_ROOT

SYNC_ID, TPDO1, TPDO2, RPDO1 = 0x080, 0x180, 0x280, 0x200
BURST_ID, END_ID = 0x7A0, 0x7E0
NODES = (1, 2, 3, 4)
TPDO2_EVERY = 50
WARMUP = 200
WAIT_FRACTION = 0.8
BURST_FRAMES = 10_000
RATES_HZ = (500.0, 1000.0)
DRAIN_S = 1.0
CLK_TCK = os.sysconf("SC_CLK_TCK")
CYCLE = struct.Struct("<I")
TPDO = struct.Struct("<IB3x")

BRIDGES = {
    "remote": "python-can-remote 0.3.0 (websocket)",
    "tcp": "berthil-tcp, hub in the responder",
    "tcp-socket": "berthil-tcp, hub in the responder, own socket",
    "tcp-batch": "berthil-tcp, hub in the responder, batched sends",
    "tcp-hubproc": "berthil-tcp, hub process",
    "virtual": "virtual, one process (reference)",
}


def cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (Linux ``/proc``)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------- responder side


def responder_bus(bridge: str, port: int, channel: str) -> tuple[can.BusABC, Callable[[], None]]:
    """The responder's end of ``bridge`` and what closes whatever it hosts."""
    address = f"127.0.0.1:{port}"
    if bridge == "remote":
        from can_remote import RemoteServer  # pip install -e '.[bench]'

        server = RemoteServer("127.0.0.1", port, channel=channel, bustype="virtual")
        threading.Thread(target=server.serve_forever, daemon=True).start()
        bus = can.Bus(interface="virtual", channel=channel)

        def close() -> None:
            server.shutdown()
            server.server_close()

        return bus, close
    if bridge in ("tcp", "tcp-socket", "tcp-batch"):
        hub = TcpHub(address).start()
        return TcpBus(address, attach_in_process=bridge != "tcp-socket"), hub.close
    if bridge == "tcp-hubproc":
        return TcpBus(address), lambda: None
    if bridge == "virtual":
        return can.Bus(interface="virtual", channel=channel), lambda: None
    raise ValueError(f"unknown bridge {bridge!r}")


@dataclass
class ResponderLog:
    n: int
    sync_rx: list[float] = field(default_factory=list)
    tpdo_tx: list[float] = field(default_factory=list)
    rpdo_count: list[int] = field(default_factory=list)
    rpdo_done: list[float] = field(default_factory=list)
    burst_count: int = 0
    burst_last_s: float = math.nan

    def __post_init__(self) -> None:
        self.sync_rx = [math.nan] * self.n
        self.tpdo_tx = [math.nan] * self.n
        self.rpdo_count = [0] * self.n
        self.rpdo_done = [math.nan] * self.n


def send_frames(bus: can.BusABC, msgs: list[can.Message], batch: bool) -> None:
    """Send ``msgs`` one by one, or in one write (``TcpBus.send_batch``)."""
    if batch:
        bus.send_batch(msgs)  # type: ignore[attr-defined]
    else:
        for m in msgs:
            bus.send(m)


def respond(bus: can.BusABC, n: int, *, batch: bool, idle_timeout_s: float = 30.0) -> ResponderLog:
    """Answer SYNCs and count commands and burst frames until the END frame."""
    out = ResponderLog(n)
    sync_rx, tpdo_tx, rpdo_count, rpdo_done = (
        out.sync_rx,
        out.tpdo_tx,
        out.rpdo_count,
        out.rpdo_done,
    )
    clock = time.monotonic
    tpdo2 = [
        can.Message(arbitration_id=TPDO2 + k, data=bytes(6), is_extended_id=False) for k in NODES
    ]
    while True:
        msg = bus.recv(idle_timeout_s)
        if msg is None:
            raise RuntimeError(f"responder: nothing received for {idle_timeout_s:g} s")
        now = clock()
        aid = msg.arbitration_id
        if aid == SYNC_ID:
            (c,) = CYCLE.unpack_from(msg.data)
            sync_rx[c] = now
            tpdo_tx[c] = clock()
            frames = [
                can.Message(arbitration_id=TPDO1 + k, data=TPDO.pack(c, k), is_extended_id=False)
                for k in NODES
            ]
            if c % TPDO2_EVERY == 0:
                frames += tpdo2
            send_frames(bus, frames, batch)
        elif RPDO1 < aid <= RPDO1 + len(NODES):
            (c,) = CYCLE.unpack_from(msg.data)
            rpdo_count[c] += 1
            if rpdo_count[c] == len(NODES):
                rpdo_done[c] = now
        elif aid == BURST_ID:
            out.burst_count += 1
            out.burst_last_s = now
        elif aid == END_ID:
            return out


def responder_main(spec: str) -> int:
    """The responder subprocess: ``--responder '{"bridge": ..., "port": ..., "n": ...}'``."""
    args = json.loads(spec)
    bus, close = responder_bus(args["bridge"], args["port"], args["channel"])
    try:
        print("ready", flush=True)
        log = respond(bus, args["n"], batch=args["bridge"] == "tcp-batch")
        print(json.dumps(vars(log)), flush=True)
        sys.stdin.read()  # the master closes our stdin once it has drained and left the bus
    finally:
        bus.shutdown()
        close()
    return 0


# ---------------------------------------------------------------------- master side


@dataclass
class RunResult:
    bridge: str
    rate_hz: float
    cycles: int
    frames_sent: int
    frames_lost: int
    late_cycles: int
    down_ms: list[float]
    up_ms: list[float]
    cmd_ms: list[float]
    round_trip_ms: list[float]
    cpu_us_per_frame: float
    burst_arrived: int
    burst_rate_per_s: float


class Run:
    """One run of one bridge at one rate: processes up, cycles, burst, results."""

    def __init__(self, bridge: str, rate_hz: float, n: int) -> None:
        self.bridge, self.rate_hz, self.n = bridge, rate_hz, n
        self.total = n + WARMUP
        self.port = free_port()
        self.channel = f"xproc{os.getpid()}_{self.port}"
        self.procs: list[subprocess.Popen[str]] = []
        self.thread_log: ResponderLog | None = None

    def _spawn(self, argv: list[str], ready: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            cwd=REPO_ROOT,
        )
        self.procs.append(proc)
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if ready not in line:
            raise RuntimeError(f"{argv[:4]} did not start: {line!r}")
        return proc

    def start(self) -> can.BusABC:
        address = f"127.0.0.1:{self.port}"
        if self.bridge == "virtual":
            bus_r, _ = responder_bus("virtual", self.port, self.channel)

            def serve() -> None:
                try:
                    self.thread_log = respond(bus_r, self.total, batch=False)
                finally:
                    bus_r.shutdown()

            self.thread = threading.Thread(target=serve, daemon=True)
            self.thread.start()
            return can.Bus(interface="virtual", channel=self.channel)
        if self.bridge == "tcp-hubproc":
            self._spawn(
                [
                    sys.executable,
                    "-m",
                    "berthil",
                    "bus",
                    "serve",
                    "--set",
                    "bus.interface=berthil-tcp",
                    "--set",
                    f"bus.channel={address}",
                ],
                "serving",
            )
        spec = json.dumps(
            {"bridge": self.bridge, "port": self.port, "channel": self.channel, "n": self.total}
        )
        self.responder = self._spawn(
            [sys.executable, str(REPO_ROOT / "tools" / "bench_xproc.py"), "--responder", spec],
            "ready",
        )
        if self.bridge == "remote":
            return can.Bus(interface="remote", channel=f"ws://{address}/")
        return can.Bus(interface="berthil-tcp", channel=address)

    def cpu_now(self) -> float:
        return cpu_s(os.getpid()) + sum(cpu_s(p.pid) for p in self.procs)

    def run(self) -> RunResult:
        bus = self.start()
        try:
            result = self._cycles(bus)
        finally:
            bus.shutdown()
            for proc in reversed(self.procs):  # the responder, then the hub process
                assert proc.stdin is not None
                proc.stdin.close()
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.terminate()
                    proc.wait(10)
        return result

    def _cycles(self, bus: can.BusABC) -> RunResult:
        n, total, period = self.n, self.total, 1.0 / self.rate_hz
        clock = time.monotonic
        sync_tx = [math.nan] * total
        cmd_tx = [math.nan] * total
        batch = self.bridge == "tcp-batch"
        up_first = [math.nan] * total
        rt_done = [math.nan] * total
        got1 = [0] * total
        got2 = [0] * total
        late = 0

        def handle(msg: can.Message, now: float) -> None:
            aid = msg.arbitration_id
            if TPDO1 < aid <= TPDO1 + len(NODES):
                c = TPDO.unpack_from(msg.data)[0]
                got1[c] += 1
                if got1[c] == 1:
                    up_first[c] = now
                if got1[c] == len(NODES):
                    rt_done[c] = now
            elif TPDO2 < aid <= TPDO2 + len(NODES):
                got2[0] += 1

        time.sleep(0.2)  # the responder's server threads settle
        cpu0 = 0.0
        t_next = clock() + 0.01
        for c in range(total):
            if c == WARMUP:
                cpu0 = self.cpu_now()
            delay = t_next - clock()
            if delay > 0:
                time.sleep(delay)
            t0 = clock()
            sync_tx[c] = t0
            bus.send(can.Message(arbitration_id=SYNC_ID, data=CYCLE.pack(c), is_extended_id=False))
            deadline = t0 + WAIT_FRACTION * period
            while got1[c] < len(NODES):
                left = deadline - clock()
                if left <= 0.0:
                    if c >= WARMUP:
                        late += 1
                    break
                msg = bus.recv(left)
                if msg is not None:
                    handle(msg, clock())
            data = CYCLE.pack(c)
            cmd_tx[c] = clock()
            send_frames(
                bus,
                [
                    can.Message(arbitration_id=RPDO1 + k, data=data, is_extended_id=False)
                    for k in NODES
                ],
                batch,
            )
            t_next = max(t_next + period, clock())
        cpu1 = self.cpu_now()
        t_burst = clock()
        burst = can.Message(arbitration_id=BURST_ID, data=bytes(8), is_extended_id=False)
        for _ in range(BURST_FRAMES):
            bus.send(burst)
        bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False))
        t_quiet = clock() + DRAIN_S
        while clock() < t_quiet:
            msg = bus.recv(0.05)
            if msg is not None:
                handle(msg, clock())
        log = self._responder_log()
        meas = range(WARMUP, total)
        frames_per_cycle = 1 + 2 * len(NODES)
        tpdo2_expected = len(NODES) * len(range(0, total, TPDO2_EVERY))
        sent = total * frames_per_cycle + tpdo2_expected
        lost = sum(len(NODES) - g for g in got1) + sum(len(NODES) - r for r in log.rpdo_count)
        lost += sum(1 for x in log.sync_rx if math.isnan(x)) + tpdo2_expected - got2[0]
        carried = n * (frames_per_cycle + len(NODES) / TPDO2_EVERY)
        return RunResult(
            bridge=self.bridge,
            rate_hz=self.rate_hz,
            cycles=n,
            frames_sent=sent,
            frames_lost=lost,
            late_cycles=late,
            down_ms=[(log.sync_rx[c] - sync_tx[c]) * 1e3 for c in meas],
            up_ms=[(up_first[c] - log.tpdo_tx[c]) * 1e3 for c in meas],
            cmd_ms=[(log.rpdo_done[c] - cmd_tx[c]) * 1e3 for c in meas],
            round_trip_ms=[(rt_done[c] - sync_tx[c]) * 1e3 for c in meas],
            cpu_us_per_frame=(cpu1 - cpu0) / carried * 1e6,
            burst_arrived=log.burst_count,
            burst_rate_per_s=log.burst_count / max(log.burst_last_s - t_burst, 1e-9),
        )

    def _responder_log(self) -> ResponderLog:
        if self.bridge == "virtual":
            self.thread.join(10)
            assert self.thread_log is not None, "responder thread failed"
            return self.thread_log
        assert self.responder.stdout is not None
        data: dict[str, Any] = json.loads(self.responder.stdout.readline())
        log = ResponderLog(data["n"])
        for key, value in data.items():
            setattr(log, key, value)
        return log


# ---------------------------------------------------------------------- table


def pct(xs: list[float], q: float) -> float:
    ys = sorted(x for x in xs if not math.isnan(x))
    if not ys:
        return math.nan
    return ys[min(len(ys) - 1, int(q * (len(ys) - 1) + 0.5))]


def run_all(iterations: int, repeats: int) -> str:
    try:
        import can_remote  # noqa: F401
    except ImportError:
        sys.exit("bench_xproc: python-can-remote is missing: pip install -e '.[bench]'")
    results: dict[tuple[str, float], list[RunResult]] = {}
    for _ in range(repeats):
        for bridge in BRIDGES:
            for rate in RATES_HZ:
                r = Run(bridge, rate, iterations).run()
                results.setdefault((bridge, rate), []).append(r)
                print(
                    f"  {bridge:12s} {rate:6.0f} Hz: lost {r.frames_lost}, late {r.late_cycles},"
                    f" rt p99 {pct(r.round_trip_ms, 0.99):.3f} ms",
                    file=sys.stderr,
                )

    def spread(values: list[float], fmt: str) -> str:
        """Median of the runs and their min-max."""
        return (
            f"{statistics.median(values):{fmt}} ({min(values):{fmt}}-{max(values):{fmt}})"
            if len(values) > 1
            else f"{values[0]:{fmt}}"
        )

    delivery = [
        "| bridge | rate [Hz] | cycles | frames lost / sent | late cycles (> 0.8 T), per run"
        " | CPU per frame [us] | burst of 10^4: arrived | burst rate [frames/s] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    latency = [
        "| bridge | rate [Hz] | SYNC one-way p50 / p99 [ms] | TPDO1 one-way p50 / p99 [ms]"
        " | 4 RPDO1 one-way p50 / p99 [ms] | round trip p50 [ms] | round trip p99 [ms], per run"
        " | round trip max [ms] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (bridge, rate), runs in results.items():
        name = BRIDGES[bridge]
        down = [x for r in runs for x in r.down_ms]
        up = [x for r in runs for x in r.up_ms]
        cmd = [x for r in runs for x in r.cmd_ms]
        rt = [x for r in runs for x in r.round_trip_ms]
        rt_max = max((x for x in rt if not math.isnan(x)), default=math.nan)
        delivery.append(
            f"| {name} | {rate:.0f} | {sum(r.cycles for r in runs):,}"
            f" | {sum(r.frames_lost for r in runs):,} / {sum(r.frames_sent for r in runs):,}"
            f" | {spread([float(r.late_cycles) for r in runs], ',.0f')}"
            f" | {spread([r.cpu_us_per_frame for r in runs], '.1f')}"
            f" | {min(r.burst_arrived for r in runs):,}"
            f" | {spread([r.burst_rate_per_s for r in runs], ',.0f')} |"
        )
        latency.append(
            f"| {name} | {rate:.0f}"
            f" | {pct(down, 0.5):.3f} / {pct(down, 0.99):.3f}"
            f" | {pct(up, 0.5):.3f} / {pct(up, 0.99):.3f}"
            f" | {pct(cmd, 0.5):.3f} / {pct(cmd, 0.99):.3f}"
            f" | {pct(rt, 0.5):.3f}"
            f" | {spread([pct(r.round_trip_ms, 0.99) for r in runs], '.3f')}"
            f" | {rt_max:.2f} |"
        )
    notes = (
        f"{repeats} run(s) x {iterations:,} cycles per bridge and rate (after {WARMUP} warm-up"
        " cycles), interleaved; per cycle SYNC + 4 RPDO1 out, 4 TPDO1 back (+ 4 TPDO2 every"
        f" {TPDO2_EVERY}th); the master waits at most {WAIT_FRACTION} of the period for the"
        " TPDO1s. One-way: send call to recv returning, across processes on CLOCK_MONOTONIC"
        " (SYNC; the first TPDO1 of a cycle; the first RPDO1 sent to the 4th received)."
        " Round trip: SYNC sent to the 4th TPDO1 received. CPU: all processes of the run per"
        " frame carried (the benchmark's own work included). Burst: 10^4 frames back to back,"
        " master to responder; *arrived* counts the responder's receipts. For comparison,"
        " python-can's `udp_multicast` (not run here: multicast is outside the loopback-only"
        " rule) lost 2,147 of a 5,000-frame burst between two processes, measured on the"
        " development machines (43 %). Percentiles pool the cycles of all runs; *per run*:"
        " median of the runs (min-max). The machine is shared: compare rows of one run."
    )
    return "\n".join(
        [notes, "", *delivery, "", *latency, "", machine_line("python-can", "python-can-remote")]
    )


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["--responder"]:
        return responder_main(args[1])
    return bench_main(
        name="bench_xproc",
        title="A CAN bus between two processes (tools/bench_xproc.py)",
        doc=__doc__,
        run=run_all,
        default_iterations=10_000,
        default_repeats=2,
        argv=args,
    )


if __name__ == "__main__":
    sys.exit(main())
